"""`xskill viz` on a small run made here (ingest -> prototype-cluster on tiny synthetic episodes,
plus a hand-made evaluation and policy curves), read back with Rerun's own RRD reader."""

from __future__ import annotations

import shutil
import socket
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import JOINTS, TEST_PROFILES
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from xskill.cli import app
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import read_episodes
from xskill.io.teleop_log import TeleopLogWriter
from xskill.io.video import write_video
from xskill.viz import viewer
from xskill.viz.skill_space import Projection

FPS = 12.5
# id -> (split, robot steps, human frames): each robot episode has a human counterpart of another length.
EPISODES = {"r0": ("train", 30, 24), "r1": ("train", 34, 28), "p0": ("prompt", 30, 26)}
ROLLOUT_STEPS = 20
runner = CliRunner()


def xskill(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def robot_frame(t: int, size: int = 64) -> np.ndarray:
    frame = np.zeros((size, size, 3), np.uint8)
    frame[:, :, 2] = np.linspace(40, 160, size, dtype=np.uint8)
    x = (3 * t) % (size - 8)
    frame[20:32, x : x + 8] = (230, 60, 40)
    return frame


def human_frame(t: int, size: int = 64) -> np.ndarray:
    frame = np.full((size, size, 3), 30, np.uint8)
    cv2.circle(frame, ((4 * t) % size, size // 2), 6, (80, 200, 90), -1)
    return frame


def write_inputs(folder: Path) -> None:
    """Robot teleop logs with two sub-tasks each, and their human counterparts as videos."""
    (folder / "logs").mkdir(parents=True)
    (folder / "videos").mkdir()
    period = int(1e9 / FPS)
    for episode_id, (split, steps, frames) in EPISODES.items():
        writer = TeleopLogWriter(folder / "logs" / f"{episode_id}.mcap", {"episode_id": episode_id, "fps": FPS, "split": split}, JOINTS)
        for t in range(steps):
            jpeg = cv2.imencode(".jpg", cv2.cvtColor(robot_frame(t), cv2.COLOR_RGB2BGR))[1].tobytes()
            q = np.full(9, 0.01 * t)
            writer.add_step(t * period, jpeg, q, np.zeros(9), q + 0.1)
            if t in (steps // 2, steps - 4):
                writer.add_event(t * period, "kettle" if t == steps // 2 else "microwave", "done")
        writer.close()
        write_video(folder / "videos" / f"{episode_id}.mp4", np.stack([human_frame(t) for t in range(frames)]), FPS,
                    {"episode_id": episode_id, "split": split, "tasks": ["kettle", "microwave"], "task_ends": [frames // 2, frames - 4]})


def write_evaluation(run: Path) -> None:
    """What the later stages will write: two rollouts (SAT's z near the human prompt's) and
    policy-training curves."""
    (run / "evaluate").mkdir()
    rng = np.random.default_rng(0)
    records = read_episodes(run / "ingest/episodes.parquet")
    prompt_index = next(r.index for r in records if r.id == "p0" and r.embodiment == "human")
    z_prompt = EpisodeStore.open(run / "skill-embed/human.zarr").get_episode(prompt_index)["z"][:ROLLOUT_STEPS]
    width = z_prompt.shape[1]
    features = {"qpos": ((9,), "float64"), "action": ((9,), "float64"),
                "z_pred": ((width,), "float32"), "z_prompt": ((width,), "float32")}
    # As evaluate writes them: trajectories in rollouts.zarr, rendered frames in rollout_frames.zarr.
    with (EpisodeStore.create(run / "evaluate/rollouts.zarr", features, FPS) as store,
          EpisodeStore.create(run / "evaluate/rollout_frames.zarr", {"image": ((48, 48, 3), "uint8")}, FPS) as frames):
        for _ in range(2):
            frames.add_episode({"image": rng.integers(0, 255, (ROLLOUT_STEPS, 48, 48, 3), dtype=np.uint8)})
            store.add_episode({"qpos": rng.normal(size=(ROLLOUT_STEPS, 9)), "action": rng.normal(size=(ROLLOUT_STEPS, 9)),
                               "z_pred": z_prompt + 0.1 * rng.normal(size=z_prompt.shape) * np.abs(z_prompt).mean(), "z_prompt": z_prompt})
    rollouts = [{"rollout_id": f"{condition}-0", "index": i, "frames_index": i, "condition": condition, "prompt_id": "p0", "prompt_embodiment": embodiment,
                 "seed": i, "score": 0.5, "full_success": False, "prompted": ["kettle", "microwave"], "completed": ["kettle"],
                 "completion_steps": [12]} for i, (condition, embodiment) in enumerate([("same", "robot"), ("cross", "human")])]
    pq.write_table(pa.Table.from_pylist(rollouts), run / "evaluate/rollouts.parquet")
    (run / "policy-train").mkdir()
    steps = np.arange(1, 11)
    pq.write_table(pa.table({"step": steps, "epoch": steps // 5, "loss": 1.0 / steps, "lr": np.full(10, 1e-4)}),
                   run / "policy-train/curves.parquet")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("viz")
    write_inputs(root / "data")
    result = xskill("run", "--until", "prototype-cluster", "--profile", TEST_PROFILES / "io.yaml", "--runs-dir", root / "runs", "--run", "viz",
                    "--set", f"ingest.teleop=[{root / 'data/logs'}]", "--set", f"ingest.videos=[{root / 'data/videos'}]")
    assert result.exit_code == 0, result.output
    run = root / "runs/viz"
    write_evaluation(run)
    return run


def read_recording(path: Path) -> dict[str, list]:
    """Entity path -> its chunks, as Rerun itself reads the file."""
    chunks: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        chunks.setdefault(chunk.entity_path.lstrip("/"), []).append(chunk)
    return chunks


def column(chunks: list, name: str) -> list:
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if name in batch.schema.names:
            return batch.column(name).to_pylist()
    raise KeyError(name)


def test_recording_has_every_view(run_dir):
    result = xskill("viz", "--runs-dir", run_dir.parent, "--run", "viz")
    assert result.exit_code == 0, result.output
    path = run_dir / "viz.rrd"
    assert f"rerun {path}" in result.output
    assert "no curves yet from sat-train" in result.output  # the stage that has not run is named
    assert len(RrdReader(path).blueprints()) == 1
    entities = read_recording(path)

    # skill space: one static cloud per embodiment with every training frame, coloured by prototype
    robot_frames = sum(EpisodeStore.open(run_dir / "augment/robot.zarr").lengths)
    cloud = entities["skill_space/robot"]
    assert [c.is_static for c in cloud] == [True]
    assert len(column(cloud, "Points3D:positions")[0]) == robot_frames
    assert len(column(cloud, "Points3D:class_ids")[0]) == robot_frames
    assert len(column(entities["skill_space/human"], "Points3D:positions")[0]) == sum(f for _, _, f in EPISODES.values())
    assert "skill_space" in entities  # the annotation context naming the prototypes

    # episodes: the default picks the train pairs and the prompt pair, both embodiments each
    for episode_id, (_, steps, frames) in EPISODES.items():
        for embodiment, length in (("robot", steps), ("human", frames)):
            base = f"episodes/{episode_id}/{embodiment}"
            assert column(entities[f"{base}/camera"], "frame") == list(range(length))
            assert column(entities[f"{base}/camera"], "EncodedImage:media_type") == [["image/jpeg"]]
            assert {f"{base}/prototype", f"{base}/subtask"} <= set(entities)
            assert column(entities[f"skill_space/episodes/{episode_id}/{embodiment}/now"], "frame") == list(range(length))
    # the sub-task lane changes where the ground truth does: start, after kettle, after microwave
    assert column(entities["episodes/r0/robot/subtask"], "frame") == [0, 16, 27]

    # rollouts: camera, joints, events, the prompt video and predicted-vs-prompt z
    for rollout_id in ("same-0", "cross-0"):
        base = f"rollouts/{rollout_id}"
        assert column(entities[f"{base}/camera"], "frame") == list(range(ROLLOUT_STEPS))
        assert len(column(entities[f"{base}/qpos"], "Scalars:scalars")[0]) == 9
        assert column(entities[f"{base}/events"], "frame") == [0, 12, ROLLOUT_STEPS - 1]
        assert len(column(entities[f"{base}/skill_similarity"], "frame")) == ROLLOUT_STEPS
        assert {f"{base}/prompt", f"skill_space/rollouts/{rollout_id}/predicted/now"} <= set(entities)
    assert column(entities["rollouts/cross-0/prompt"], "frame") == list(range(EPISODES["p0"][2]))  # the human prompt video
    assert "rollouts/summary" in entities

    # training: one entity per stage and metric, skill-embed split by embodiment, on the step
    # timeline and on frame (the one the viewer opens on) alike
    curves = pq.read_table(run_dir / "skill-embed/curves.parquet").to_pylist()
    robot_steps = [row["step"] for row in curves if row["embodiment"] == "robot"]
    assert column(entities["training/skill-embed/loss/robot"], "step") == robot_steps
    assert column(entities["training/skill-embed/loss/robot"], "frame") == robot_steps
    assert column(entities["training/policy-train/loss"], "step") == list(range(1, 11))
    assert "training/policy-train/lr" in entities and "training/policy-train/epoch" not in entities


def test_chosen_episodes_only(run_dir, tmp_path):
    path = tmp_path / "p0.rrd"
    result = xskill("viz", "--runs-dir", run_dir.parent, "--run", "viz", "--show", "episodes", "--episodes", "p0", "--save", path)
    assert result.exit_code == 0, result.output
    shown = {e.split("/")[1] for e in read_recording(path) if e.startswith("episodes/")}
    assert shown == {"p0"}
    assert not any(e.startswith(("training", "rollouts")) for e in read_recording(path))


def test_unknown_episode_is_a_clear_error(run_dir, tmp_path):
    result = xskill("viz", "--runs-dir", run_dir.parent, "--run", "viz", "--episodes", "r0,nope", "--save", tmp_path / "x.rrd")
    assert result.exit_code == 1
    assert "unknown episode id 'nope'" in result.output and "valid ids include p0, r0, r1" in result.output
    assert not (tmp_path / "x.rrd").exists()


def test_missing_stages_show_the_rest(run_dir, tmp_path):
    run = tmp_path / "runs/partial"
    shutil.copytree(run_dir, run, ignore=shutil.ignore_patterns("viz.rrd"))
    shutil.rmtree(run / "prototype-cluster")
    shutil.rmtree(run / "evaluate")
    result = xskill("viz", "--runs-dir", run.parent, "--run", "partial")
    assert result.exit_code == 0, result.output
    assert "prototype-cluster/assignments.parquet is missing" in result.output
    assert "rollouts: not shown: evaluate/rollouts.parquet is missing" in result.output
    entities = read_recording(run / "viz.rrd")
    assert "Points3D:colors" in entities["skill_space/robot"][0].to_record_batch().schema.names  # embodiment colour
    assert "episodes/r0/robot/camera" in entities and "episodes/r0/robot/prototype" not in entities
    assert not any(e.startswith("rollouts") for e in entities)

    result = xskill("viz", "--runs-dir", run.parent, "--run", "partial", "--show", "rollouts")
    assert result.exit_code == 1 and "nothing to show" in result.output


def test_unknown_view_is_an_error(run_dir, tmp_path):
    result = xskill("viz", "--runs-dir", run_dir.parent, "--run", "viz", "--show", "embedings", "--save", tmp_path / "x.rrd")
    assert result.exit_code == 1 and "unknown view 'embedings'" in result.output


def test_projection_keeps_the_largest_variance_directions():
    rng = np.random.default_rng(0)
    z = np.zeros((500, 16))
    z[:, 0] = 1.0  # unit-length z, spread over three directions with decreasing variance
    z[:, 1:4] = rng.normal(size=(500, 3)) * [0.3, 0.2, 0.1]
    points = Projection.fit(z)(z)
    assert points.shape == (500, 3)
    spread = points.std(0)
    assert spread[0] > spread[1] > spread[2] > 0.05
    assert np.allclose(points.mean(0), 0, atol=1e-5)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def listen_addresses(port: int) -> set[str]:
    """Local addresses (hex, as the kernel lists them) with a socket listening on `port`."""
    rows = [line.split() for line in Path("/proc/net/tcp").read_text().splitlines()[1:]]
    return {row[1].split(":")[0] for row in rows if int(row[1].split(":")[1], 16) == port and row[3] == "0A"}


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads the kernel's socket table")
def test_serve_listens_on_localhost_only(run_dir, tmp_path):
    path = tmp_path / "s.rrd"
    assert xskill("viz", "--runs-dir", run_dir.parent, "--run", "viz", "--show", "training", "--save", path).exit_code == 0
    web, grpc = free_port(), free_port()
    server = viewer.serve(path, web, grpc)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
            assert b"<html" in page.read()
        assert listen_addresses(web) == listen_addresses(grpc) == {"0100007F"}  # 127.0.0.1, not 0.0.0.0
    finally:
        viewer.stop(server)
    assert not viewer.listening(web)
