# tiny: every stage end to end in minutes on a 2-core CPU. A dozen demonstrations, small models,
# few iterations: it proves the pipeline works, not that the method does (see `kitchen`).
seed: 0
engine:
  workers: 2
sim:
  render_size: 96
  # The scripted operator needs a median 330 steps for four sub-tasks, 458 for the slowest 5 %
  # (the paper's human operators did them in 280): demonstrations and rollouts get 480 steps.
  # See README, "Deviations".
  max_steps: 480
collect:
  train_episodes: 12
  prompt_episodes: 2
  # the test order is the paper's (the default); the closed-loop checks roll out a validation order
  validation_orders:
    - [kettle, bottom_burner, light_switch, slide_cabinet]
augment:
  size: 72
  crop: 64
  preview_clips: 4
skill:
  frames_per_video: 32
  clip_len: 24  # the kitchen's ~2 s time scale (see kitchen.yaml)
  tcn_pos_window: 12
  tcn_neg_window: 36
  width: 64
  layers: 2
  ff: 128
  prototypes: 128  # more prototypes than width: a small encoder otherwise collapses to one z
  freeze_prototypes_iters: 1
  batch_videos: 4
  lr: 3.0e-4
  # 360 steps: both losses leave their chance levels after ~150 (docs/lab/performance.md, "The `tiny` run")
  iterations: 60
  eval_every: 60
  embed_batch: 64
sat:
  tokens: 32
  layout: cross  # as kitchen
  demos_per_batch: 8
  layers: 2
  ff: 128
  epochs: 8
  batch: 128
  imagined_share: 0.5  # as kitchen
  imagined_speeds: [1.0, 1.5]  # as kitchen
policy:
  obs: state
  prediction: sample
  relative_actions: true
  down_dims: [32, 64, 128]
  lr: 1.0e-3
  epochs: 8
  batch: 128
  warmup_steps: 20
  eval_every: 200
  eval_rollouts: 1
eval:
  max_steps: 480
  rollouts: 2
  tracked_cross_rollouts: 2  # as kitchen
