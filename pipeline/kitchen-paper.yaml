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
  # every (done, next) transition demonstrated about equally often, as in `kitchen`
  order_sampler: even_transitions
  prompt_episodes: 5
  # Test orders (evaluate, `xskill report`) and validation orders (the labs, the in-training
  # closed-loop checks): never trained on. The paper's order is the first test order; the others were
  # drawn once, keeping the orders the scripted operator completed on 3 of 3 seeds:
  #   python bench/draw_orders.py --profile kitchen --seed 28 --test 3 --validation 6 --every-first
  held_out_orders:
    - [microwave, kettle, light_switch, slide_cabinet]
    - [microwave, light_switch, hinge_cabinet, bottom_burner]
    - [light_switch, kettle, microwave, top_burner]
  validation_orders:
    - [kettle, bottom_burner, light_switch, slide_cabinet]
    - [kettle, microwave, top_burner, bottom_burner]
    - [hinge_cabinet, light_switch, top_burner, bottom_burner]
    - [slide_cabinet, top_burner, hinge_cabinet, light_switch]
    - [kettle, light_switch, bottom_burner, hinge_cabinet]
    - [kettle, bottom_burner, light_switch, microwave]
    - [top_burner, light_switch, kettle, slide_cabinet]
    - [light_switch, bottom_burner, slide_cabinet, top_burner]
    - [microwave, hinge_cabinet, slide_cabinet, light_switch]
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
  # the z of a step up to 16 steps from the window's own, as in `kitchen` (README, "Deviations")
  z_jitter: 16
eval:
  max_steps: 480
  rollouts: 50
