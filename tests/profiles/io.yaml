# Ingest + augment on files the tests write themselves (no simulation).
extends: tiny
engine:
  workers: 1
augment:
  size: 48
  crop: 40
  blur_kernel: 5
  preview_clips: 2
collect:
  enabled: false
ingest:
  render_sphere: false
skill:
  frames_per_video: 8
  clip_len: 4
  width: 32
  layers: 1
  heads: 2
  ff: 64
  prototypes: 64
  freeze_prototypes_iters: 0
  batch_videos: 2
  iterations: 2
  embed_batch: 16
