"""ingest and augment through the CLI on logs and videos the tests write themselves."""


import cv2
import numpy as np
import torch
from conftest import TEST_PROFILES, write_clip, write_log
from typer.testing import CliRunner

from xskill.cli import app
from xskill.config import load_profile
from xskill.data.augment import ClipAugmenter, random_crop
from xskill.data.frames import resample_indices, speed_up
from xskill.engine.runs import read_lock
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import read_episodes
from xskill.io.video import write_video

PROFILE = str(TEST_PROFILES / "io.yaml")
runner = CliRunner()


def xskill(*args):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_ingest_augment_end_to_end(data_dir, tmp_path):
    runs = str(tmp_path / "runs")
    common = ["--profile", PROFILE, "--runs-dir", runs, "--run", "e2e", "--until", "prototype-cluster", "--set"]
    sources = [f"ingest.teleop=[{data_dir / 'logs'}]", "--set", f"ingest.videos=[{data_dir / 'videos'}]"]
    result = xskill("run", *common, *sources)
    assert result.exit_code == 0, result.output
    run = tmp_path / "runs" / "e2e"
    robot = EpisodeStore.open(run / "ingest/robot.zarr")
    human = EpisodeStore.open(run / "ingest/human.zarr")
    assert robot.lengths == [30, 35, 40] and human.lengths == [24, 28]
    assert robot.get_episode(0, ["image"])["image"].shape == (30, 64, 64, 3)
    table = read_episodes(run / "ingest/episodes.parquet")
    assert [r.embodiment for r in table] == ["robot"] * 3 + ["human"] * 2
    assert table[0].tasks == ["kettle"] and table[0].task_ends == [15] and len(table[0].source_sha256) == 64
    assert table[3].tasks == ["kettle"] and table[3].task_ends == [10]
    aug = EpisodeStore.open(run / "augment/robot.zarr")
    assert aug.lengths == robot.lengths and aug.get_episode(0)["image"].shape[1:] == (48, 48, 3)
    assert (run / "augment/preview.png").stat().st_size > 0

    before = read_lock(run)["stages"]
    again = xskill("run", *common, *sources)
    assert again.exit_code == 0 and again.output.count("skipped, up to date") == 4
    assert read_lock(run)["stages"] == before  # nothing reran, nothing recommitted

    status = xskill("status", *[a for a in common if a not in ("--until", "prototype-cluster")], *sources, "--set", "augment.size=56")
    assert "augment" in status.output and "augment.size: 48 -> 56" in status.output
    assert status.output.count("up to date") == 1  # ingest; augment and what reads it are stale
    assert status.output.count("upstream 'augment' changed") == 2


def test_bad_inputs_fail_cleanly_or_are_skipped(data_dir, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "text.mcap").write_text("not mcap")
    write_log(bad / "undecodable.mcap", steps=10, corrupt_image_at=4)
    truncated = write_log(bad / "truncated.mcap", steps=30)
    truncated.write_bytes(truncated.read_bytes()[:1500])
    (bad / "broken.mp4").write_bytes(b"\x00" * 100)
    empty = cv2.VideoWriter(str(bad / "empty.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10, (64, 64))
    empty.release()  # a container with no frames
    args = ["ingest", "--profile", PROFILE, "--runs-dir", str(tmp_path / "runs"), "--run", "bad",
            "--teleop", str(data_dir / "logs"), "--teleop", str(bad), "--videos", str(bad), "--videos", str(data_dir / "videos")]
    result = xskill(*args)
    assert result.exit_code == 1
    for name, why in [("text.mcap", "not a readable MCAP file"), ("undecodable.mcap", "step 4"),
                      ("truncated.mcap", ""), ("broken.mp4", "OpenCV cannot open"), ("empty.mp4", "")]:
        assert name in result.output and why in result.output, (name, result.output)
    assert not (tmp_path / "runs/bad/ingest").exists()  # nothing half-written committed

    result = xskill(*args, "--skip-bad")
    assert result.exit_code == 0, result.output
    report = (tmp_path / "runs/bad/ingest/report.md").read_text()
    assert "Rejected files: 5" in report and "undecodable.mcap" in report
    assert EpisodeStore.open(tmp_path / "runs/bad/ingest/robot.zarr").n_episodes == 3  # good logs kept
    assert EpisodeStore.open(tmp_path / "runs/bad/ingest/human.zarr").n_episodes == 2


def test_profile_typo_exits_nonzero(tmp_path):
    result = xskill("run", "--profile", PROFILE, "--runs-dir", str(tmp_path), "--set", "augment.sizee=3")
    assert result.exit_code == 1 and "did you mean 'augment.size'" in result.output


def test_augmentation_is_consistent_within_a_clip_and_differs_across_clips():
    torch.manual_seed(0)
    params = load_profile("tiny", ["augment.size=48", "augment.crop=40", "augment.blur_kernel=5", "augment.grayscale_p=0.5"]).augment
    frame = np.random.default_rng(0).integers(0, 255, (48, 48, 3), dtype=np.uint8)
    clips = torch.from_numpy(np.broadcast_to(frame, (16, 4, 48, 48, 3)).copy())
    out = ClipAugmenter(params)(clips)
    assert out.shape == (16, 4, 3, 40, 40)
    for clip in out:  # identical input frames stay identical within a clip
        assert torch.allclose(clip, clip[0].expand_as(clip), atol=1e-5)
    assert not torch.allclose(out[0], out[1])  # independent draws across clips


def test_random_crop_takes_one_window_per_clip():
    rows, cols = np.meshgrid(np.arange(20), np.arange(20), indexing="ij")
    frame = np.stack([rows, cols, rows + cols], -1).astype(np.uint8)  # each pixel names its place
    clips = torch.from_numpy(np.broadcast_to(frame, (32, 3, 20, 20, 3)).copy())
    out = random_crop(clips, 12, torch.Generator().manual_seed(0))
    assert out.shape == (32, 3, 3, 12, 12)
    tops, lefts = out[:, :, 0, 0, 0], out[:, :, 1, 0, 0]
    assert (tops == tops[:, :1]).all() and (lefts == lefts[:, :1]).all()  # one window per clip
    assert tops.max() <= 8 and lefts.max() <= 8 and len(set(tops[:, 0].tolist())) > 3
    for clip, top, left in zip(out, tops[:, 0], lefts[:, 0], strict=True):
        window = torch.from_numpy(frame[top : top + 12, left : left + 12]).permute(2, 0, 1)
        assert torch.equal(clip[0], window)


def _augment_only(jitter, grayscale_p=0.0):
    """Mid-range frames (no clipping) through one kind of augmentation, un-normalised back to [0, 1]."""
    overrides = ["augment.size=40", "augment.crop=40", "augment.blur_p=0", f"augment.grayscale_p={grayscale_p}",
                 "augment.jitter_p=1", f"augment.jitter={list(jitter)}"]
    params = load_profile("tiny", overrides).augment
    clips = torch.from_numpy(np.random.default_rng(1).integers(90, 165, (8, 2, 40, 40, 3), dtype=np.uint8))
    augmenter = ClipAugmenter(params, generator=torch.Generator().manual_seed(0))
    out = augmenter(clips) * augmenter.std + augmenter.mean
    return clips.permute(0, 1, 4, 2, 3).double() / 255, out.double()


def _luma(x):
    return (x * torch.tensor([0.299, 0.587, 0.114], dtype=x.dtype).view(1, 1, 3, 1, 1)).sum(2)


def test_each_colour_augmentation_does_what_it_says():
    x, y = _augment_only((0.4, 0, 0, 0))  # brightness: one gain per clip
    gain = y / x
    assert torch.allclose(gain, gain[:, :1, :1, :1, :1].expand_as(gain), atol=1e-4)
    assert gain.std() > 0.01  # and different gains across clips
    x, y = _augment_only((0, 0.4, 0, 0))  # contrast: each frame keeps its mean luma
    assert torch.allclose(_luma(y).mean((2, 3)), _luma(x).mean((2, 3)), atol=1e-4)
    assert not torch.allclose(y, x, atol=1e-3)
    x, y = _augment_only((0, 0, 0.4, 0))  # saturation and hue keep every pixel's luma
    assert torch.allclose(_luma(y), _luma(x), atol=1e-4) and not torch.allclose(y, x, atol=1e-3)
    x, y = _augment_only((0, 0, 0, 0.1))
    assert torch.allclose(_luma(y), _luma(x), atol=1e-4) and not torch.allclose(y, x, atol=1e-3)
    x, y = _augment_only((0, 0, 0, 0), grayscale_p=1.0)  # grayscale: luma in every channel
    assert torch.allclose(y, _luma(x)[:, :, None].expand_as(y), atol=1e-4)


def test_resample_indices():
    stamps = np.arange(30) / 30.0
    idx = resample_indices(stamps, 10.0)
    np.testing.assert_array_equal(idx, np.arange(0, 30, 3))
    np.testing.assert_array_equal(resample_indices(stamps, None), np.arange(30))


def test_speed_up_keeps_one_frame_in_one_and_a_half():
    np.testing.assert_array_equal(speed_up(6, 1.5), [0, 1, 3, 4])
    np.testing.assert_array_equal(speed_up(5, 1.0), np.arange(5))
    assert len(speed_up(280, 1.5)) == 187


def test_sim_state_of_the_wrong_size_is_rejected_naming_the_log(data_dir, tmp_path):
    """The test logs carry a 5-value simulator state: re-rendering them as the sphere agent must
    fail for each log with the sizes, not crash the stage."""
    result = xskill("ingest", "--profile", PROFILE, "--runs-dir", str(tmp_path / "runs"), "--run", "sphere",
                    "--set", "ingest.render_sphere=true", "--teleop", str(data_dir / "logs"))
    assert result.exit_code == 1
    assert "robot0.mcap: cannot replay its simulator state in the kitchen model" in result.output
    assert "3 bad input file(s)" in result.output


def test_ingest_of_own_videos_needs_no_profile_and_no_collect(tmp_path):
    """`xskill ingest --videos clip.mp4` under the default profile: own files switch the simulated
    collect off, so nothing upstream is missing."""
    clip = write_clip(tmp_path / "clip.mp4", frames=20)
    result = xskill("ingest", "--videos", str(clip), "--runs-dir", str(tmp_path / "runs"))
    assert result.exit_code == 0, result.output
    table = read_episodes(tmp_path / "runs" / "tiny" / "ingest" / "episodes.parquet")
    assert [r.embodiment for r in table] == ["human"] and table[0].length > 0
    assert not (tmp_path / "runs" / "tiny" / "collect").exists()


def _ramp_clip(path, fps: float, height: int, width: int, seconds: float = 2.0):
    """A clip whose grey level rises from 0 to 200 over its duration: a frame's level says when it was."""
    n = round(seconds * fps)
    levels = np.round(np.arange(n) * 200 / (n - 1)).astype(np.uint8)
    frames = np.broadcast_to(levels[:, None, None, None], (n, height, width, 3)).copy()
    write_video(path, frames, fps, {"tasks": ["kettle"], "task_ends": [n - 1]})
    return n


def test_videos_of_any_rate_and_size_go_into_one_store(tmp_path):
    """Clips at 10-60 fps, landscape, portrait and square, ingest in one command: every episode at
    the store's rate (duration x rate frames, each the source frame shown at its time) and frame size (padded),
    with the source rate and size in the episodes table."""
    clips = tmp_path / "clips"
    clips.mkdir()
    sources = {10: (240, 320), 15: (480, 270), 25: (96, 128), 30: (360, 640), 60: (128, 128)}
    for fps, (h, w) in sources.items():
        _ramp_clip(clips / f"clip{fps:02d}.mp4", fps, h, w)
    result = xskill("ingest", "--videos", str(clips), "--runs-dir", str(tmp_path / "runs"), "--run", "mixed",
                    "--set", "ingest.fps=10", "--set", "ingest.frame_size=[60,80]")
    assert result.exit_code == 0, result.output
    ingest = tmp_path / "runs" / "mixed" / "ingest"
    store = EpisodeStore.open(ingest / "human.zarr")
    assert store.fps == 10 and store.lengths == [20] * 5  # 2 s x 10 fps each
    table = read_episodes(ingest / "episodes.parquet")
    assert [(r.source_fps, (r.source_height, r.source_width)) for r in table] == list(sources.items())
    assert all(r.fps == 10 and r.length == 20 and r.task_ends == [19] for r in table)
    for index, fps in enumerate(sources):
        episode = store.get_episode(index, ["image", "timestamp"])
        assert episode["image"].shape == (20, 60, 80, 3)
        np.testing.assert_allclose(episode["timestamp"], np.arange(20) / 10)
        # frame k of the store is the source frame shown at k / 10 s (the latest not after it)
        expected = np.round(np.floor(np.arange(20) / 10 * fps + 1e-9) * 200 / (2 * fps - 1))
        centre = episode["image"][:, 30, 40, 0].astype(float)
        assert np.abs(centre - expected).max() <= 6, (fps, centre, expected)
    portrait = store.get_episode(1, ["image"])["image"]  # 480x270 padded into 60x80: bars left and right
    assert portrait[:, :, :15].max() <= 16 and portrait[5, :, 25:55].mean() > 16
    assert "Conformed to their store's rate and frame size: 5" in (ingest / "report.md").read_text()


def test_a_video_slower_than_its_store_is_refused_with_the_reason(tmp_path):
    clips = tmp_path / "clips"
    clips.mkdir()
    _ramp_clip(clips / "a_fast.mp4", 30, 48, 64)
    _ramp_clip(clips / "b_slow.mp4", 5, 48, 64)
    args = ["ingest", "--videos", str(clips), "--runs-dir", str(tmp_path / "runs"), "--run", "slow", "--set", "ingest.fps=10"]
    refused = xskill(*args)
    assert refused.exit_code == 1
    assert "b_slow.mp4: 5 fps is slower than this store's 10 fps" in refused.output
    assert not (tmp_path / "runs" / "slow" / "ingest" / "episodes.parquet").exists()
    kept = xskill(*args, "--skip-bad")
    assert kept.exit_code == 0, kept.output
    assert [r.source_fps for r in read_episodes(tmp_path / "runs" / "slow" / "ingest" / "episodes.parquet")] == [30]
