name: realworld
seed: 0
engine:
  workers: 2
  executor: local
  ray_address: null
  processes: 1
  device: auto
sim:
  render_size: 128
  max_steps: 480
  init_noise: 0.01
  camera:
    distance: 2.2
    azimuth: 70.0
    elevation: -35.0
    lookat:
    - -0.2
    - 0.5
    - 2.0
collect:
  enabled: false
  train_episodes: 150
  prompt_episodes: 5
  tasks_per_episode: 4
  order_sampler: even_transitions
  held_out_orders:
  - - microwave
    - kettle
    - light_switch
    - slide_cabinet
  - - microwave
    - light_switch
    - hinge_cabinet
    - bottom_burner
  - - light_switch
    - kettle
    - microwave
    - top_burner
  validation_orders:
  - - kettle
    - bottom_burner
    - light_switch
    - slide_cabinet
  - - kettle
    - microwave
    - top_burner
    - bottom_burner
  - - hinge_cabinet
    - light_switch
    - top_burner
    - bottom_burner
  - - slide_cabinet
    - top_burner
    - hinge_cabinet
    - light_switch
  - - kettle
    - light_switch
    - bottom_burner
    - hinge_cabinet
  - - kettle
    - bottom_burner
    - light_switch
    - microwave
  - - top_burner
    - light_switch
    - kettle
    - slide_cabinet
  - - light_switch
    - bottom_burner
    - slide_cabinet
    - top_burner
  - - microwave
    - hinge_cabinet
    - slide_cabinet
    - light_switch
  max_attempts_per_episode: 5
  stuck_steps: 40
  speed_variation: 0.2
  action_noise: 0.0
  action_noise_phases:
  - reach
  jpeg_quality: 90
ingest:
  teleop:
  - /work/rwdata/logs
  videos:
  - /work/rwdata/clips
  lerobot: []
  lerobot_features:
    camera: observation.images.front
    qpos: observation.state
    action: action
    qvel: observation.velocity
    sim_state: null
    embodiment: robot
  video_embodiment: human
  render_sphere: false
  max_resolution: 480
  fps: 10.0
  frame_size:
  - 360
  - 480
  fit: pad
  skip_bad: false
  topics:
    image: /camera/front/image
    joint_state: /robot/joint_state
    action: /robot/action
    events: /task/events
    sim_state: /sim/state
augment:
  fps: 10.0
  size: 72
  crop: 64
  jitter:
  - 0.4
  - 0.4
  - 0.1
  - 0.1
  jitter_p: 0.8
  grayscale_p: 0.2
  blur_kernel: 11
  blur_sigma:
  - 1.0
  - 2.0
  blur_p: 0.2
  preview_clips: 6
skill:
  frames_per_video: 50
  clip_len: 20
  clip_frames: first_last
  clip_input: frames+motion
  width: 128
  layers: 2
  heads: 4
  ff: 512
  prototypes: 32
  freeze_prototypes_iters: 1
  sinkhorn_iters: 3
  sinkhorn_eps: 0.03
  temperature: 0.1
  center_per_embodiment: false
  embodiment_adversary: 0.0
  swav_coef: 0.5
  tcn_coef: 1.0
  tcn_pos_window: 6
  tcn_neg_window: 16
  tcn_negatives: 16
  tcn_temperature: 0.1
  batch_videos: 20
  iterations: 200
  lr: 0.0003
  warmup_steps: 0
  checkpoint_every: 50
  eval_every: 100
  eval_episodes: 8
  eval_stride: 4
  embed_batch: 256
  retrieval_queries: 5000
sat:
  obs: image+proprio
  image_feature: 64
  image_encoder: conv3
  image_shift: 4
  tokens: 100
  layout: cross
  demos_per_batch: 16
  imagined_share: 0.5
  imagined_segments: 4
  imagined_candidates: 1
  imagined_speeds:
  - 1.0
  - 1.5
  list_speeds:
  - 1.0
  - 1.0
  list_dropout: 0.0
  layers: 2
  heads: 4
  ff: 512
  epochs: 10
  batch: 256
  lr: 0.001
  obs_range_floor: 0.2
  obs_noise: 0.01
  joint_noise: 0.6
  holdout_fraction: 0.1
  checkpoint_every: 200
policy:
  obs: image+proprio
  condition: z
  image_feature: 64
  image_encoder: conv3
  image_shift: 4
  obs_range_floor: 0.2
  obs_noise: 0.01
  z_jitter: 16
  z_noise: 0.5
  obs_horizon: 2
  pred_horizon: 16
  action_horizon: 8
  execution: chunks
  ensemble_decay: 0.2
  network: mlp
  down_dims:
  - 256
  - 512
  - 1024
  kernel: 5
  groups: 8
  mlp_width: 512
  mlp_depth: 4
  mlp_film: false
  relative_actions: false
  prediction: sample
  train_timesteps: 100
  inference_steps: 10
  ema_power: 0.75
  lr: 0.001
  weight_decay: 1.0e-06
  warmup_steps: 500
  batch: 256
  epochs: 50
  checkpoint_every: 500
  eval_every: 0
  eval_rollouts: 4
eval:
  rollouts: 10
  max_steps: 480
  obs_noise: 0.01
  speeds:
  - 1.0
  - 1.5
  seed: 0
  record_frames: 1
  batch: 25
  tracked_cross_rollouts: 4
