# Ingest + augment on files the tests write themselves (no simulation).
extends: tiny
engine:
  workers: 1
augment:
  size: 40
  crop: 32
  blur_kernel: 5
  preview_clips: 2
collect:
  enabled: false
