# realworld: your own robot teleop logs (MCAP, docs/data-formats.md) and human videos, e.g.
#   xskill ingest --profile realworld --teleop logs/ --videos clips/
# No simulation: nothing is collected or re-rendered. Skill discovery uses the side camera at
# 10 fps (the paper's real-kitchen setting: positive window 6, negative window 16, batch 20, K 32).
# The evaluate stage needs the simulated kitchen; on real data stop at policy-train.
extends: kitchen-paper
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
  tcn_pos_window: 6
  tcn_neg_window: 16
  batch_videos: 20
  iterations: 500
  prototypes: 32
