# kitchen: a real result on a CPU in a few hours. Skill discovery from video (both embodiments),
# a low-dimensional state policy conditioned on z, smaller networks and fewer iterations than the
# paper so every stage fits the machine; everything else as the paper.
seed: 0
engine:
  workers: 2
sim:
  render_size: 128
  # The scripted operator needs ~315 steps for four sub-tasks (the paper's human operators did
  # them in 280): demonstrations and rollouts get 400 steps. See README, "Deviations".
  max_steps: 400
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
  iterations: 25
  embed_batch: 256
sat:
  tokens: 100
  layers: 4
  epochs: 40
  batch: 256
policy:
  obs: state
  down_dims: [128, 256, 512]
  epochs: 60
  batch: 256
eval:
  max_steps: 400
  rollouts: 50
