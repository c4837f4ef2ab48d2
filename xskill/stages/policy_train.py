"""policy-train: the skill-conditioned diffusion policy pi(a | s, z), trained on the robot episodes
with their own ground-truth z (teacher forcing). EMA weights and the normalisers are saved inside
the checkpoint."""

from __future__ import annotations

from xskill.engine.executor import progress_bar, training_progress
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.stages.inputs import robot_episodes
from xskill.train.checkpoint import pick_device
from xskill.train.policy import save_policy, train_policy


def run(ctx: StageContext) -> dict:
    profile = ctx.profile
    _, episodes = robot_episodes(ctx, profile.policy.obs)
    if not episodes:
        raise StageFailed("policy-train: no robot training episodes")
    with progress_bar() as bar:
        policy, curves = train_policy(episodes, profile.policy, ctx.work, pick_device(profile.engine.device), profile.seed,
                                      training_progress(bar, "policy-train"))
    save_policy(ctx.out / "policy.pt", policy)
    curves.write(ctx.out / "curves.parquet")
    last = curves.rows[-1]
    return {"steps": int(last["step"]), "final_loss": round(float(last["loss"]), 5)}
