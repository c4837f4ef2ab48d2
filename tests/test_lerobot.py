"""LeRobot datasets in and out. The tests write datasets in LeRobot's published layouts themselves
(v2.1: a file per episode; v3.0: episodes concatenated in shared Parquet and MP4 files, the task
strings as the pandas index of meta/tasks.parquet), independently of xskill's writer."""

import json

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from conftest import TEST_PROFILES, write_clip
from typer.testing import CliRunner

from xskill.cli import app
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import read_episodes

PROFILE = str(TEST_PROFILES / "io.yaml")
FPS = 10
CAMERA = "observation.images.front"
runner = CliRunner()


def xskill(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def frames_of(episode: int, length: int, size=(48, 64)) -> np.ndarray:
    """A bar that moves one column a frame, at a row that says which episode it is."""
    frames = np.zeros((length, *size, 3), np.uint8)
    for t in range(length):
        frames[t, :, (2 * t) % size[1] : (2 * t) % size[1] + 6] = (250, 120, 20)
        frames[t, 4 * episode : 4 * episode + 4] = 200
    return frames


def episode_arrays(episode: int, length: int) -> dict[str, np.ndarray]:
    t = np.arange(length, dtype=np.float32)[:, None]
    qpos = 0.01 * t + 0.1 * episode + np.arange(9, dtype=np.float32) * 0.001
    return {"observation.state": qpos, "action": qpos + 0.05}


def _video(path, frames):
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (frames.shape[2], frames.shape[1]))
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()


def _rows(episode: int, length: int, first_index: int, task_index: list[int]) -> pa.Table:
    arrays = episode_arrays(episode, length)
    columns = {name: pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), 9) for name, a in arrays.items()}
    columns |= {"timestamp": pa.array(np.arange(length, dtype=np.float32) / FPS), "frame_index": pa.array(np.arange(length)),
                "episode_index": pa.array(np.full(length, episode)), "index": pa.array(np.arange(first_index, first_index + length)),
                "task_index": pa.array(np.asarray(task_index, dtype=np.int64))}
    return pa.table(columns)


def _features(size=(48, 64)) -> dict:
    video = {"dtype": "video", "shape": [*size, 3], "names": ["height", "width", "channels"],
             "info": {"video.fps": FPS, "video.codec": "mpeg4"}}
    return {CAMERA: video, "observation.images.wrist": video,
            "observation.state": {"dtype": "float32", "shape": [9], "names": None},
            "action": {"dtype": "float32", "shape": [9], "names": None},
            **{k: {"dtype": "int64", "shape": [1], "names": None} for k in ("frame_index", "episode_index", "index", "task_index")},
            "timestamp": {"dtype": "float32", "shape": [1], "names": None}}


# Three episodes: the first two do "open the microwave" then "move the kettle", the third only the kettle.
LENGTHS = [20, 24, 16]
TASKS = ["open the microwave", "move the kettle"]
TASK_INDEX = [[0] * 8 + [1] * 12, [0] * 10 + [1] * 14, [1] * 16]


def write_v3(root) -> None:
    pieces, rows, start, seconds = [], [], 0, 0.0
    for e, length in enumerate(LENGTHS):
        pieces.append(_rows(e, length, start, TASK_INDEX[e]))
        row = {"episode_index": e, "tasks": [TASKS[i] for i in dict.fromkeys(TASK_INDEX[e])], "length": length,
               "data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": start, "dataset_to_index": start + length}
        for key in (CAMERA, "observation.images.wrist"):
            row |= {f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                    f"videos/{key}/from_timestamp": seconds, f"videos/{key}/to_timestamp": seconds + length / FPS}
        rows.append(row)
        start, seconds = start + length, seconds + length / FPS
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(pa.concat_tables(pieces), root / "data/chunk-000/file-000.parquet")
    every = np.concatenate([frames_of(e, n) for e, n in enumerate(LENGTHS)])
    _video(root / f"videos/{CAMERA}/chunk-000/file-000.mp4", every)
    _video(root / "videos/observation.images.wrist/chunk-000/file-000.mp4", 255 - every)
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows), root / "meta/episodes/chunk-000/file-000.parquet")
    # what pandas' DataFrame.to_parquet writes for a frame indexed by the (unnamed) task string
    tasks = pa.table({"task_index": pa.array([0, 1]), "__index_level_0__": pa.array(TASKS)})
    pq.write_table(tasks, root / "meta/tasks.parquet")
    info = {"codebase_version": "v3.0", "robot_type": "test", "total_episodes": 3, "total_frames": sum(LENGTHS),
            "total_tasks": 2, "chunks_size": 1000, "fps": FPS, "splits": {"train": "0:2", "prompt": "2:3"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", "features": _features()}
    (root / "meta/info.json").write_text(json.dumps(info))


def write_v21(root) -> None:
    start = 0
    (root / "meta").mkdir(parents=True)
    for e, length in enumerate(LENGTHS):
        (root / "data/chunk-000").mkdir(parents=True, exist_ok=True)
        pq.write_table(_rows(e, length, start, TASK_INDEX[e]), root / f"data/chunk-000/episode_{e:06d}.parquet")
        for key, frames in ((CAMERA, frames_of(e, length)), ("observation.images.wrist", 255 - frames_of(e, length))):
            _video(root / f"videos/chunk-000/{key}/episode_{e:06d}.mp4", frames)
        start += length
    lines = [{"episode_index": e, "tasks": [TASKS[i] for i in dict.fromkeys(TASK_INDEX[e])], "length": n} for e, n in enumerate(LENGTHS)]
    (root / "meta/episodes.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    (root / "meta/tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": t}) + "\n" for i, t in enumerate(TASKS)))
    info = {"codebase_version": "v2.1", "robot_type": "test", "total_episodes": 3, "total_frames": sum(LENGTHS), "total_tasks": 2,
            "chunks_size": 1000, "fps": FPS, "splits": {"train": "0:3"},
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4", "features": _features()}
    (root / "meta/info.json").write_text(json.dumps(info))


def assert_same_episodes(store: EpisodeStore, records, lengths=LENGTHS):
    """The test's episodes, frame for frame (within the MP4 codec's loss) and action for action."""
    assert store.lengths == lengths
    for e, record in enumerate(records):
        episode = store.get_episode(record.index, ["image", "qpos", "action"])
        expected = episode_arrays(e, lengths[e])
        np.testing.assert_allclose(episode["qpos"], expected["observation.state"], atol=1e-6)
        np.testing.assert_allclose(episode["action"], expected["action"], atol=1e-6)
        error = np.abs(episode["image"].astype(int) - frames_of(e, lengths[e]).astype(int))
        assert error.mean() < 4, (e, error.mean())


def test_both_layouts_ingest_with_tasks_splits_and_the_chosen_camera(tmp_path):
    for version, write in (("v3.0", write_v3), ("v2.1", write_v21)):
        dataset = tmp_path / version / "pick_place"
        write(dataset)
        result = xskill("ingest", "--lerobot", dataset, "--runs-dir", tmp_path / "runs", "--run", version)
        assert result.exit_code == 0, result.output
        ingest = tmp_path / "runs" / version / "ingest"
        records = read_episodes(ingest / "episodes.parquet")
        assert [r.id for r in records] == ["pick_place-000000", "pick_place-000001", "pick_place-000002"]
        assert [r.tasks for r in records] == [TASKS, TASKS, TASKS[1:]]
        assert [r.task_ends for r in records] == [[7, 19], [9, 23], [15]]
        assert [r.split for r in records] == (["train", "train", "prompt"] if version == "v3.0" else ["train"] * 3)
        robot = EpisodeStore.open(ingest / "robot.zarr")
        assert robot.fps == FPS and {"qvel", "timestamp"} <= set(robot.features)
        assert_same_episodes(robot, records)  # the front camera, not the (inverted) wrist one


def test_missing_feature_is_refused_naming_the_dataset_and_the_choices(tmp_path):
    write_v3(tmp_path / "ds")
    result = xskill("ingest", "--lerobot", tmp_path / "ds", "--runs-dir", tmp_path / "runs",
                    "--set", "ingest.lerobot_features.camera=observation.images.top")
    assert result.exit_code == 1
    assert "ds/meta/info.json: no video feature 'observation.images.top'" in result.output
    assert f"its videos: {CAMERA}, observation.images.wrist" in result.output
    (tmp_path / "ds/meta/info.json").write_text("{}")
    broken = xskill("ingest", "--lerobot", tmp_path / "ds", "--runs-dir", tmp_path / "runs")
    assert broken.exit_code == 1 and "codebase_version '' is not one this reader knows" in broken.output


def test_lerobot_data_trains_and_round_trips_through_export(tmp_path):
    """A LeRobot robot dataset and two human clips through the tiny profile's stages up to the
    policy; then `xskill export` and ingest of the export give back the same episodes."""
    dataset = tmp_path / "pick_place"
    write_v3(dataset)
    clips = tmp_path / "clips"
    clips.mkdir()
    for k in range(2):
        write_clip(clips / f"human{k}.mp4", frames=30, fps=FPS)
    runs = tmp_path / "runs"
    result = xskill("run", "--profile", PROFILE, "--runs-dir", runs, "--run", "lr", "--until", "policy-train",
                    "--set", f"ingest.lerobot=[{dataset}]", "--set", f"ingest.videos=[{clips}]",
                    "--set", "policy.eval_every=0", "--set", "policy.epochs=2", "--set", "sat.epochs=1")
    assert result.exit_code == 0, result.output
    assert (runs / "lr/policy-train/policy.pt").is_file()

    out = tmp_path / "export"
    exported = xskill("export", "--run", "lr", "--runs-dir", runs, "--lerobot", out)
    assert exported.exit_code == 0, exported.output
    info = json.loads((out / "robot/meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 3 and info["total_frames"] == sum(LENGTHS)
    assert info["splits"] == {"train": "0:2", "prompt": "2:3"} and info["features"][CAMERA]["shape"] == [48, 64, 3]
    check_published_v3_layout(out / "robot")
    check_published_v3_layout(out / "human")
    again = xskill("export", "--run", "lr", "--runs-dir", runs, "--lerobot", out)
    assert again.exit_code == 1 and "exists; export into a new folder" in again.output

    back = xskill("ingest", "--lerobot", out / "robot", "--runs-dir", runs, "--run", "back")
    assert back.exit_code == 0, back.output
    records = read_episodes(runs / "back/ingest/episodes.parquet")
    assert [r.tasks for r in records] == [TASKS, TASKS, TASKS[1:]] and [r.split for r in records] == ["train", "train", "prompt"]
    assert_same_episodes(EpisodeStore.open(runs / "back/ingest/robot.zarr"), records)
    human = xskill("ingest", "--lerobot", out / "human", "--runs-dir", runs, "--run", "back-human",
                   "--set", "ingest.lerobot_features.embodiment=human")
    assert human.exit_code == 0, human.output
    assert EpisodeStore.open(runs / "back-human/ingest/human.zarr").lengths == [30, 30]


def check_published_v3_layout(root) -> None:
    """What LeRobot's v3.0 loader relies on (lerobot 0.4: datasets/utils.py, lerobot_dataset.py),
    checked on the files themselves, as the lerobot package does not install beside this torch."""
    info = json.loads((root / "meta/info.json").read_text())
    for key in ("codebase_version", "fps", "features", "total_episodes", "total_frames", "total_tasks", "chunks_size",
                "data_path", "video_path", "splits", "data_files_size_in_mb", "video_files_size_in_mb"):
        assert key in info, key
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in episodes] == list(range(info["total_episodes"]))  # looked up by position
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert data["index"].to_pylist() == list(range(info["total_frames"]))  # the global row number
    for name, feature in info["features"].items():
        if feature["dtype"] == "video":
            assert name not in data.column_names
            total = 0
            for e in episodes:  # episodes follow each other in one MP4, from_timestamp = frames before / fps
                assert e[f"videos/{name}/from_timestamp"] == total / info["fps"]
                total += e["length"]
            capture = cv2.VideoCapture(str(root / info["video_path"].format(video_key=name, chunk_index=0, file_index=0)))
            assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == total and capture.get(cv2.CAP_PROP_FPS) == info["fps"]
        elif feature["shape"] != [1]:  # vectors: float32 lists of the declared width
            assert data.schema.field(name).type == pa.list_(pa.float32(), feature["shape"][0])
    for e in episodes:
        rows = data.slice(e["dataset_from_index"], e["length"])
        assert set(rows["episode_index"].to_pylist()) == {e["episode_index"]}
        np.testing.assert_allclose(rows["timestamp"].to_numpy(), np.arange(e["length"]) / info["fps"], atol=1e-6)
    tasks = pq.read_table(root / "meta/tasks.parquet")
    pandas = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas["index_columns"] == ["task"] and tasks["task_index"].to_pylist() == list(range(info["total_tasks"]))
    stats = json.loads((root / "meta/stats.json").read_text())
    assert all(set(s) >= {"min", "max", "mean", "std", "count"} for s in stats.values())
