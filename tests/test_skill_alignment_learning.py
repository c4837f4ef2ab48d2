"""The skill space must align two embodiments: a learning test on a small synthetic world.

Two differently drawn agents (a white square, an orange ring) do the same three motion primitives
in random order over the same background: reach object k and switch it on (it fills in as the
agent works on it). The primitive is the ground-truth sub-task label. Nothing in training sees the
labels; training must still leave both losses' chance levels and put frames of the same
primitive of both agents near each other, well beyond what the untrained encoder does.

The kitchen's contrast in miniature: a thick arm reaching from a corner against a 2-pixel dot. What
the frames show most is then the arm, and the objects already switched on (how far the episode
has got); the motion token (`skill.clip_input`) is what aligns the two.
"""

import numpy as np
import pytest
import torch

from xskill.config import AugmentParams, SkillParams
from xskill.data.sources import ArrayFrameSource
from xskill.eval.alignment import alignment_metrics
from xskill.train.skill_discovery import SkillModel, chance_levels, embed_source, train_skill_model

SIZE = 44
AUGMENT = AugmentParams(size=SIZE, crop=40, blur_p=0.0)
CPU = torch.device("cpu")
OBJECTS = [(6, 6), (6, 32), (32, 19)]  # top-left corners of the three 6x6 objects
OBJECT_COLOURS = [(220, 40, 40), (40, 200, 40), (60, 90, 230)]
HOME = np.array([22.0, 22.0])
SEGMENT = 16  # frames per primitive: there and back


ARM_BASE = np.array([43.0, 43.0])  # the bottom-right corner


def draw_agent(frame: np.ndarray, centre: np.ndarray, embodiment: str, looks: str) -> None:
    """looks: 'markers' (a square and a ring of about one size) or 'arm_and_dot' (the kitchen's contrast)."""
    y, x = np.round(centre).astype(int)
    if embodiment == "robot" and looks == "arm_and_dot":  # a grey 6-pixel-thick arm from the corner to the hand
        for point in ARM_BASE + np.linspace(0, 1, 60)[:, None] * (centre - ARM_BASE):
            py, px = np.round(point).astype(int)
            frame[max(py - 3, 0) : py + 3, max(px - 3, 0) : px + 3] = 200
    elif embodiment == "robot":  # a white filled square
        frame[max(y - 3, 0) : y + 3, max(x - 3, 0) : x + 3] = 255
    elif looks == "arm_and_dot":  # an orange 2x2 dot
        frame[y - 1 : y + 1, x - 1 : x + 1] = (255, 150, 0)
    else:  # an orange ring
        yy, xx = np.ogrid[: frame.shape[0], : frame.shape[1]]
        ring = np.abs(np.hypot(yy - y, xx - x) - 3.5) < 1.0
        frame[ring] = (255, 150, 0)


def toy_episode(order: list[int], embodiment: str, looks: str) -> tuple[np.ndarray, np.ndarray]:
    """Frames (T, SIZE, SIZE, 3) and per-frame primitive labels of one demonstration."""
    frames, labels = [], []
    done = [0.0, 0.0, 0.0]
    for primitive in order:
        target = np.array(OBJECTS[primitive], float) + 3
        for t in range(SEGMENT):
            phase = t / (SEGMENT - 1)
            reach = min(2 * phase, 2 - 2 * phase)  # out, then back home
            if phase > 0.3:
                done[primitive] = min(1.0, (phase - 0.3) / 0.4)
            frame = np.full((SIZE, SIZE, 3), 70, np.uint8)
            for k, (oy, ox) in enumerate(OBJECTS):
                frame[oy : oy + 6, ox : ox + 6] = 30
                fill = int(round(6 * done[k]))
                frame[oy + 6 - fill : oy + 6, ox : ox + 6] = OBJECT_COLOURS[k]
            draw_agent(frame, HOME + reach * (target - HOME), embodiment, looks)
            frames.append(frame)
            labels.append(primitive)
    return np.stack(frames), np.array(labels)


def toy_world(videos: int, seed: int, looks: str = "markers") -> tuple[dict, dict]:
    """Each embodiment gets its own random orders (the same primitives, not the same videos)."""
    rng = np.random.default_rng(seed)
    sources, labels = {}, {}
    for embodiment in ("robot", "human"):
        episodes = [toy_episode(list(rng.permutation(3)), embodiment, looks) for _ in range(videos)]
        sources[embodiment] = ArrayFrameSource([f for f, _ in episodes])
        labels[embodiment] = [lab for _, lab in episodes]
    return sources, labels


def toy_params(**changes) -> SkillParams:
    base = dict(
        frames_per_video=24, clip_len=8, width=32, layers=1, heads=2, ff=64, prototypes=16,
        freeze_prototypes_iters=0, tcn_pos_window=3, tcn_neg_window=10, batch_videos=8, iterations=20,
        lr=1e-3, checkpoint_every=10_000, embed_batch=64,
    )  # fmt: skip
    return SkillParams(**(base | changes))


def alignment(model: SkillModel, sources: dict, labels: dict, params: SkillParams) -> dict[str, float]:
    z, lab, who = [], [], []
    for embodiment, source in sources.items():
        for episode_z, episode_labels in zip(embed_source(model, source, params, AUGMENT, CPU, embodiment), labels[embodiment], strict=True):
            z.append(episode_z)
            lab.append(episode_labels)
            who.append(np.full(len(episode_z), embodiment))
    z_all = np.concatenate(z)
    with torch.no_grad():
        ids = model.prototypes(torch.from_numpy(z_all)).argmax(1).numpy()
    return alignment_metrics(ids, z_all, np.concatenate(lab), np.concatenate(who))


pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest


def test_training_aligns_the_two_embodiments(tmp_path):
    params = toy_params(lr=3e-4, iterations=30)  # 120 steps, ~12 s on one core
    sources, labels = toy_world(videos=16, seed=0)
    torch.manual_seed(0)
    untrained = SkillModel(params, AUGMENT.crop)
    before = alignment(untrained, sources, labels, params)
    initial_prototypes = untrained.prototypes.weight.detach().clone()

    model, curves = train_skill_model(sources, params, AUGMENT, tmp_path, CPU, seed=0)
    after = alignment(model, sources, labels, params)

    chance = chance_levels(params)
    last = curves.rows[-8:]
    assert np.mean([r["swav"] for r in last]) < 0.75 * chance["swav_chance"]  # measured: 0.55 of chance
    assert np.mean([r["tcn"] for r in last]) < 0.5 * chance["tcn_chance"]  # measured: 0.16
    # the prototypes learn (a frozen layer keeps its rows) and both embodiments share them
    moved = torch.nn.functional.cosine_similarity(model.prototypes.weight.detach(), initial_prototypes, dim=1)
    assert moved.mean() < 0.999  # measured 0.9975; a frozen layer gives exactly 1
    assert after["nmi"] > 0.25  # measured 0.44; untrained 0.0; without Sinkhorn everything lands on one prototype
    assert after["shared_prototypes"] > 0.3
    for direction in ("human_to_robot", "robot_to_human"):  # measured 0.95 / 0.94 against 0.58 / 0.59 untrained
        assert after[f"retrieval/{direction}"] > 0.8
        assert after[f"retrieval/{direction}"] > before[f"retrieval/{direction}"] + 0.2


def test_the_motion_token_aligns_an_arm_with_a_dot(tmp_path):
    """The kitchen's failure and its fix on the toy: with the frames alone the skill space follows
    the arm and the episode's progress; with the motion token it aligns what is being done."""
    sources, labels = toy_world(videos=16, seed=0, looks="arm_and_dot")
    after = {}
    for clip_input in ("frames", "frames+motion"):
        params = toy_params(lr=3e-4, iterations=30, clip_input=clip_input)  # 120 steps, ~20 s on one core
        model, _ = train_skill_model(sources, params, AUGMENT, tmp_path / clip_input, CPU, seed=0)
        after[clip_input] = alignment(model, sources, labels, params)
    # measured: frames 0.40 / 0.47, frames+motion 0.87 / 0.87 (every query is on another episode)
    for direction in ("human_to_robot", "robot_to_human"):
        assert after["frames+motion"][f"retrieval/{direction}"] > 0.75
        assert after["frames+motion"][f"retrieval/{direction}"] > after["frames"][f"retrieval/{direction}"] + 0.2
    assert after["frames+motion"]["nmi"] > 0.3  # measured 0.41; frames 0.13
