import numpy as np
import pytest

from xskill.io.episode_store import EpisodeStore, ImageSource
from xskill.io.tables import EpisodeRecord, read_episodes, subtask_labels, write_episodes


def make_store(path, lengths, chunk=8):
    store = EpisodeStore.create(path, {"image": ((4, 4, 3), "uint8"), "qpos": ((2,), "float64")}, fps=10, chunk_frames=chunk)
    for e, n in enumerate(lengths):
        image = np.zeros((n, 4, 4, 3), np.uint8) + np.arange(n, dtype=np.uint8)[:, None, None, None]
        store.add_episode({"image": image, "qpos": np.stack([np.full(n, e), np.arange(n)], 1).astype(float)})
    store.close()
    return EpisodeStore.open(path)


def test_layout_and_episode_access(tmp_path):
    store = make_store(tmp_path / "s.zarr", [5, 13, 7])
    assert store.lengths == [5, 13, 7] and store.fps == 10
    assert list(store.group["meta/episode_ends"][:]) == [5, 18, 25]
    assert store.group["data/image"].chunks[0] == 8  # chunked along time, not per frame
    ep = store.get_episode(1)
    assert ep["image"].shape == (13, 4, 4, 3) and np.all(ep["qpos"][:, 0] == 1)
    np.testing.assert_array_equal(store.window(1, "qpos", 3, 6)[:, 1], [3, 4, 5])
    np.testing.assert_array_equal(store.window(2, "qpos", 5, 100)[:, 1], [5, 6])  # clipped to the episode
    frames = ImageSource(store).frames(1, np.array([12, 0, 4]))
    np.testing.assert_array_equal(frames[:, 0, 0, 0], [12, 0, 4])


def test_rejects_mismatched_streams(tmp_path):
    store = EpisodeStore.create(tmp_path / "m.zarr", {"a": ((), "float32"), "b": ((), "float32")}, fps=10)
    with pytest.raises(ValueError, match="mismatched length"):
        store.add_episode({"a": np.zeros(3), "b": np.zeros(4)})
    with pytest.raises(ValueError, match="differ from the store"):
        store.add_episode({"a": np.zeros(3)})


def test_episode_table_and_labels(tmp_path):
    rec = EpisodeRecord("e1", "robot", 0, "x.mcap", "00", 12.5, 10, ["kettle", "microwave"], [3, 7], "train")
    write_episodes(tmp_path / "t.parquet", [rec])
    assert read_episodes(tmp_path / "t.parquet") == [rec]
    assert list(subtask_labels(rec)) == ["kettle"] * 4 + ["microwave"] * 4 + ["none"] * 2


def test_chunks_written_by_the_store_read_back_with_plain_zarr(tmp_path, monkeypatch):
    """The store encodes chunk files itself; any Zarr reader must see exactly what was added."""
    import zarr

    import xskill.io.episode_store as episode_store

    monkeypatch.setattr(episode_store, "FLUSH_BYTES", 3000)  # many flushes, each several chunks
    rng = np.random.default_rng(0)
    features = {"image": ((3, 5, 3), "uint8"), "z": ((4,), "float32"), "step": ((), "int64")}
    store = EpisodeStore.create(tmp_path / "r.zarr", features, fps=10, chunk_frames=8)
    episodes = []
    for n in (3, 21, 8, 1, 30, 5):  # shorter than, equal to and across chunks; a short last chunk
        episode = {
            "image": rng.integers(0, 256, (n, 3, 5, 3), dtype=np.uint8),
            "z": rng.normal(size=(n, 4)).astype(">f4"),  # big-endian input is stored as the store's dtype
            "step": np.arange(n),
        }
        store.add_episode(episode)
        episodes.append(episode)
    store.close()
    for key in features:
        written = zarr.open_array(str(tmp_path / "r.zarr" / "data" / key), mode="r")[:]
        np.testing.assert_array_equal(written, np.concatenate([e[key] for e in episodes]))
        assert written.dtype == np.dtype(features[key][1])
