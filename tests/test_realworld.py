"""The realworld profile on a rig's own files: teleop logs plus unlabelled human clips of other
rates and sizes, through every stage up to the policy (the evaluate stage needs the simulation)."""

import json

from conftest import write_clip, write_log
from typer.testing import CliRunner

from xskill.cli import app
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import read_episodes
from xskill.train.sat import load_sat

runner = CliRunner()
# The realworld profile with the networks and data sizes shrunk to seconds on a CPU.
SMALL = ["engine.workers=1", "engine.device=cpu", "ingest.frame_size=[48,64]", "augment.size=44", "augment.crop=40",
         "augment.blur_kernel=5", "augment.preview_clips=2", "skill.frames_per_video=8", "skill.clip_len=4",
         "skill.tcn_pos_window=2", "skill.tcn_neg_window=4", "skill.width=32", "skill.layers=1", "skill.heads=2",
         "skill.ff=64", "skill.prototypes=16", "skill.freeze_prototypes_iters=0", "skill.batch_videos=2",
         "skill.iterations=2", "skill.embed_batch=16", "sat.tokens=8", "sat.layers=1", "sat.ff=64", "sat.epochs=1",
         "sat.batch=16", "policy.mlp_width=32", "policy.mlp_depth=2", "policy.image_feature=16", "policy.epochs=1",
         "policy.batch=16", "policy.warmup_steps=1"]


def test_rig_logs_and_unlabelled_clips_run_through_policy_train(tmp_path):
    logs, clips = tmp_path / "logs", tmp_path / "clips"
    logs.mkdir()
    clips.mkdir()
    for k, steps in enumerate((30, 36, 40)):
        write_log(logs / f"rig{k}.mcap", steps=steps, fps=15)
    write_clip(clips / "phone.mp4", frames=60, fps=30)  # no sidecar: no labels, as real videos come
    write_clip(clips / "webcam.mp4", frames=24, fps=12)
    sets = [item for key in SMALL for item in ("--set", key)]
    result = runner.invoke(app, ["run", "--profile", "realworld", "--runs-dir", str(tmp_path / "runs"), "--run", "rig",
                                 "--until", "policy-train", "--set", f"ingest.teleop=[{logs}]",
                                 "--set", f"ingest.videos=[{clips}]", *sets,
                                 # the profile's memory of executed skills, at the small clips' scale
                                 "--set", "sat.skill_memory=[0,4]"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    run = tmp_path / "runs" / "rig"
    human = EpisodeStore.open(run / "ingest/human.zarr")
    assert human.fps == 10 and human.lengths == [20, 20]  # 2 s each, at the profile's 10 fps
    assert EpisodeStore.open(run / "ingest/robot.zarr").lengths == [20, 24, 26]  # 15 fps logs at 10 fps
    assert [r.tasks for r in read_episodes(run / "ingest/episodes.parquet") if r.embodiment == "human"] == [[], []]

    metrics = json.loads((run / "prototype-cluster/metrics.json").read_text())
    assert "human" in metrics["skipped"]["retrieval"] and "nmi/robot" in metrics["trained"]
    summary = (run / "prototype-cluster/summary.md").read_text()
    assert "retrieval" in summary and "skipped" in summary.lower() and "usage" in summary.lower()
    assert "prototype-cluster: skipped retrieval" in result.output
    assert (run / "policy-train/policy.pt").is_file()
    sat = load_sat(run / "sat-train/sat.pt")
    assert sat.clip_steps == 4 and sat.clip_config["image_size"] == 40  # skill.clip_len frames, at the robot's rate
