import numpy as np
import pytest
from conftest import JOINTS, write_log

from xskill.config import TopicMap
from xskill.io.teleop_log import TeleopLogError, TeleopLogWriter, read_teleop_log


def test_round_trip(tmp_path):
    path = write_log(tmp_path / "a.mcap", steps=20, episode_id="ep-7", split="prompt")
    log = read_teleop_log(path)
    assert log.metadata["episode_id"] == "ep-7" and log.metadata["split"] == "prompt"
    assert log.fps == 12.5
    assert len(log.images) == 20 and log.image_format == "jpeg"
    assert log.joint_names == JOINTS
    np.testing.assert_allclose(log.qpos[:, 0], 0.01 * np.arange(20))
    np.testing.assert_allclose(log.action - log.qpos, 0.1)
    assert log.sim_state.shape == (20, 5) and log.sim_state[3, 0] == 3
    assert log.completed_tasks() == (["kettle"], [10])
    assert np.all(np.diff(log.timestamps_ns) == 80_000_000)


def test_topic_map_reads_renamed_topics(tmp_path):
    topics = TopicMap(image="/cam/rgb", joint_state="/arm/joints", action="/arm/cmd")
    writer = TeleopLogWriter(tmp_path / "b.mcap", {"fps": 10}, JOINTS, topics)
    for k in range(5):
        writer.add_step(k * 100_000_000, b"\xff\xd8", np.zeros(9), np.zeros(9), np.ones(9))
    writer.close()
    with pytest.raises(TeleopLogError, match="no messages on topic '/robot/action'"):
        read_teleop_log(tmp_path / "b.mcap")
    assert len(read_teleop_log(tmp_path / "b.mcap", topics).images) == 5


def test_not_mcap(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_text("hello, I am text")
    with pytest.raises(TeleopLogError, match=r"x\.mcap: not a readable MCAP file"):
        read_teleop_log(path)


def test_truncated(tmp_path):
    path = write_log(tmp_path / "t.mcap", steps=40)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(TeleopLogError, match=r"t\.mcap"):
        read_teleop_log(path)


def test_stream_that_stops_early(tmp_path):
    path = write_log(tmp_path / "short.mcap", steps=30, image_steps=20)
    with pytest.raises(TeleopLogError, match=r"'/camera/front/image' has no message within half a control period of step 20 of 30 \(20 messages for 30 actions\)"):
        read_teleop_log(path)


def test_camera_dropping_a_frame_is_aligned_to_the_nearest(tmp_path):
    writer = TeleopLogWriter(tmp_path / "drop.mcap", {"fps": 10}, JOINTS)
    for k in range(6):
        writer.add_step(k * 100_000_000, None if k == 3 else bytes([k]), np.zeros(9), np.zeros(9), np.ones(9))
    writer.close()
    with pytest.raises(TeleopLogError, match="step 3"):
        read_teleop_log(tmp_path / "drop.mcap")
