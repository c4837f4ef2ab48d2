# kitchen: a real run on a CPU (about 95 min on 2 cores). Skill discovery from video (both embodiments),
# a low-dimensional state policy conditioned on z, smaller networks and fewer iterations than the
# paper so every stage fits the machine; everything else as the paper.
seed: 0
engine:
  workers: 2
sim:
  render_size: 128
  # The scripted operator needs a median 330 steps for four sub-tasks, 458 for the slowest 5 %
  # (the paper's human operators did them in 280): demonstrations and rollouts get 480 steps.
  # See README, "Deviations".
  max_steps: 480
collect:
  train_episodes: 150
  prompt_episodes: 1
augment:
  size: 124
  crop: 112
skill:
  frames_per_video: 50
  width: 128
  layers: 4
  ff: 512
  prototypes: 128
  batch_videos: 8
  # ~38 steps per iteration (300 videos / 8); one step is ~6 s on this 2-core CPU.
  iterations: 8
  embed_batch: 256
sat:
  tokens: 100
  layers: 4
  # An epoch is every robot frame (~50k, ~195 steps of ~2 s here): three epochs fit the machine.
  epochs: 3
  batch: 256
policy:
  obs: state
  # 64/128/256 costs 0.5-0.7 s per step of 256 here; 128/256/512 costs ten times more (~6 s).
  down_dims: [64, 128, 256]
  epochs: 12
  batch: 256
eval:
  max_steps: 480
  rollouts: 50
