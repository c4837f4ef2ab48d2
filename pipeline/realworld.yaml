# realworld: your own robot teleop logs (MCAP, docs/data-formats.md) and human videos, on a CPU:
#   xskill run --profile my-rig.yaml --until policy-train      (my-rig.yaml: `extends: realworld`)
# `kitchen`'s networks (the camera at 64 px through a three-layer CNN for SAT and the policy, the
# skill encoder at width 128 / 2 layers), with no simulation: nothing is collected or re-rendered,
# and nothing is rolled out (the evaluate stage needs the simulated kitchen). Skill discovery uses
# the paper's real-kitchen setting at 10 fps: positive window 6, negative window 16, batch 20, K 32.
# kitchen-paper keeps the paper's full-size networks for a GPU.
extends: kitchen
collect:
  enabled: false
ingest:
  render_sphere: false
  max_resolution: 480
  # Phones and webcams at 25-60 fps, landscape or portrait, go into one store per embodiment: every
  # episode is resampled to 10 fps and padded into 360x480 (docs/data-formats.md).
  fps: 10
  frame_size: [360, 480]
augment:
  fps: 10
skill:
  # ~2 s a clip at 10 fps, as `kitchen`'s 24 frames at 12.5
  clip_len: 20
  tcn_pos_window: 6
  tcn_neg_window: 16
  batch_videos: 20
  prototypes: 32
  # Passes over the videos: the step count grows with the data (20 logs and 20 clips: 2 steps a
  # pass). The paper's 500 passes do not fit a CPU; README gives the cost per stage.
  iterations: 200
policy:
  # no simulator to roll the checks out in
  eval_every: 0
  # the batch the 20-log timing in README was measured at (`kitchen` trains the camera policy in
  # batches of 128: twice the steps at the same cost a sample)
  batch: 256
