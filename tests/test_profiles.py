from pathlib import Path

import pytest

from xskill.config import PROFILE_DIR, ProfileError, load_profile


def test_every_shipped_profile_loads():
    for path in PROFILE_DIR.glob("*.yaml"):
        assert load_profile(path).name == path.stem


def test_unknown_key_names_it_and_the_closest(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("augment:\n  sise: 3\n")
    with pytest.raises(ProfileError, match=r"bad\.yaml: unknown key 'augment\.sise' \(did you mean 'augment\.size'\?\)"):
        load_profile(path)


def test_wrong_type_names_path_and_type(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("engine:\n  workers: many\n")
    with pytest.raises(ProfileError, match=r"'engine\.workers': Input should be a valid integer.*'many'"):
        load_profile(path)


def test_set_goes_through_the_same_validation():
    assert load_profile("tiny", ["augment.size=160"]).augment.size == 160
    with pytest.raises(ProfileError, match=r"augment.crop \(64\) must not exceed augment.size \(50\)"):
        load_profile("tiny", ["augment.size=50"])
    with pytest.raises(ProfileError, match=r"unknown key 'augment\.szie' \(did you mean 'augment\.size'\?\)"):
        load_profile("tiny", ["augment.szie=64"])
    with pytest.raises(ProfileError, match=r"'augment\.crop'.*valid integer"):
        load_profile("tiny", ["augment.crop=big"])
    with pytest.raises(ProfileError, match="expected key=value"):
        load_profile("tiny", ["augment.crop"])
    with pytest.raises(ProfileError, match=r"sat\.obs \(image\+proprio\) and policy\.obs \(state\) differ"):
        load_profile("kitchen", ["policy.obs=state"])
    with pytest.raises(ProfileError, match=r"skill\.width \(128\) wide: sat\.image_feature is 64"):
        load_profile("kitchen", ["sat.image_encoder=skill"])
    assert load_profile("kitchen", ["sat.image_encoder=skill", "sat.image_feature=128"]).sat.image_encoder == "skill"
    with pytest.raises(ProfileError, match=r"sat\.skill_memory .* needs sat\.obs 'image\+proprio' \(got 'state'\)"):
        load_profile("kitchen-state", ["sat.skill_memory=[0, 64]"])
    with pytest.raises(ProfileError, match=r"needs skill\.clip_frames 'first_last'"):
        load_profile("kitchen", ["sat.skill_memory=[0]", "skill.clip_frames=all"])


def test_extends_and_unknown_profile(tmp_path):
    child = tmp_path / "child.yaml"
    child.write_text("extends: tiny\nseed: 5\n")
    assert load_profile(child).seed == 5
    with pytest.raises(ProfileError, match="unknown profile 'nope'"):
        load_profile("nope")
    assert Path(PROFILE_DIR / "tiny.yaml").exists()
