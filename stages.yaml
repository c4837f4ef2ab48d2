# The pipeline DAG. Each stage names:
#   module   the Python module whose run(ctx) builds the stage's outputs
#   deps     upstream stages whose committed outputs it reads
#   inputs   profile keys whose values are files or folders (hashed by content)
#   params   profile keys it reads (a section name covers all its keys)
#   outs     what it commits inside runs/<run>/<stage>/
#   when     (optional) a boolean profile key that switches the stage on
#   options  (optional) command-line options of its own command, each setting a profile key
#   data_parallel  (optional) it trains on engine.processes ranks, or under torchrun on its ranks
# A stage reruns when its command, upstream fingerprints, input contents, params or code change.
stages:
  collect:
    help: Scripted-teleoperator demonstrations in the simulated Franka kitchen, written as MCAP teleop logs.
    module: xskill.stages.collect
    when: collect.enabled
    params: [seed, sim, collect]
    outs: [logs, report.md, attempts.parquet]
  ingest:
    help: Teleop logs (MCAP), videos and LeRobot datasets -> per-embodiment episode stores (Zarr) and the episodes table; simulated logs are also re-rendered as the sphere agent.
    module: xskill.stages.ingest
    deps: [collect]
    inputs: [ingest.teleop, ingest.videos, ingest.lerobot]
    params: [collect.enabled, sim.render_size, sim.camera, ingest]
    outs: [robot.zarr, human.zarr, episodes.parquet, report.md]
    options:
      teleop: {param: ingest.teleop, kind: paths, help: ".mcap teleop logs or folders of them (replaces the profile's list)"}
      videos: {param: ingest.videos, kind: paths, help: "video files or folders (replaces the profile's list)"}
      lerobot: {param: ingest.lerobot, kind: paths, help: "LeRobot dataset folders, v2.1 or v3.0 (replaces the profile's list; features: ingest.lerobot_features)"}
      embodiment: {param: ingest.video_embodiment, kind: text, help: "embodiment of the videos"}
      skip-bad: {param: ingest.skip_bad, kind: flag, help: "ingest the good files and report the bad ones instead of failing"}
  augment:
    help: Training-resolution frames, low-dimensional statistics and a preview of the random augmentations.
    module: xskill.stages.augment
    deps: [ingest]
    params: [seed, augment]
    outs: [robot.zarr, human.zarr, stats.json, preview.png]
  skill-embed:
    help: Learn the skill space shared by both embodiments (skill encoder + prototypes), then embed every frame as z.
    module: xskill.stages.skill_embed
    data_parallel: true
    deps: [ingest, augment]
    params: [seed, engine.device, augment, skill]
    outs: [model.pt, curves.parquet, robot.zarr, human.zarr, untrained, trained_on.json]
  prototype-cluster:
    help: Prototype of every frame, prototype usage, and how well the skill space aligns the embodiments.
    module: xskill.stages.prototype_cluster
    deps: [ingest, augment, skill-embed]
    params: [seed, augment.crop, skill]
    outs: [assignments.parquet, usage.json, metrics.json, summary.md]
  sat-train:
    help: Skill Alignment Transformer (predicts the skill to execute from a demonstration's skill list and the robot's state).
    module: xskill.stages.sat_train
    data_parallel: true
    deps: [ingest, augment, skill-embed]
    params: [seed, engine.device, augment.crop, sat]
    outs: [sat.pt, curves.parquet, metrics.json, trained_on.json]
  policy-train:
    help: "Diffusion policy conditioned on the robot episodes' own z (or their sub-task, or nothing; see policy.condition), with closed-loop checks during training."
    module: xskill.stages.policy_train
    data_parallel: true
    deps: [ingest, augment, skill-embed]
    # sim.init_noise and eval.*: the closed-loop checks during training (policy.eval_every, on the
    # validation orders; seeded by `seed`, so `xskill ablate eval.seed ...` evaluates the same policy
    # on other seeds)
    params: [seed, engine.device, augment.size, augment.crop, policy, sim.init_noise, eval.obs_noise, eval.max_steps]
    outs: [policy.pt, curves.parquet, trained_on.json]
  evaluate:
    help: Rollouts in the kitchen prompted by unseen task orders (same embodiment, other embodiment at each speed, and a control; or the task / none conditions); results table.
    module: xskill.stages.evaluate
    deps: [ingest, augment, skill-embed, sat-train, policy-train]
    params: [seed, sim, augment, skill, policy.obs, policy.condition, eval]
    outs: [rollouts.parquet, rollouts.zarr, results.json, results.md]
