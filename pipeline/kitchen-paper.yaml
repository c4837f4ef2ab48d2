# kitchen-paper: the paper's settings (Table 4 and the authors' code): 600 demonstrations rendered
# at 384x384 and downsampled to 112x112, full-size networks, an image + proprioception policy.
# Meant for a GPU machine.
seed: 0
engine:
  workers: 8
  device: auto
sim:
  render_size: 384
  # The scripted operator needs a median 330 steps for four sub-tasks, 458 for the slowest 5 %
  # (the paper's human operators did them in 280): demonstrations and rollouts get 480 steps.
  # See README, "Deviations".
  max_steps: 480
collect:
  train_episodes: 600
  prompt_episodes: 5
augment:
  size: 124
  crop: 112
skill:
  frames_per_video: 100
  width: 256
  layers: 8
  prototypes: 128
  freeze_prototypes_iters: 3
  batch_videos: 16
  iterations: 100
sat:
  obs: image+proprio
  tokens: 100
  layers: 16
  epochs: 100
policy:
  obs: image+proprio
  down_dims: [256, 512, 1024]
  epochs: 100
  batch: 128
  inference_steps: 16
eval:
  max_steps: 480
  rollouts: 50
