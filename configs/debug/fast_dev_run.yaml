# Overlay: one batch of train/val/test, no loggers or checkpoints (smoke test).
trainer:
  fast_dev_run: true
  callbacks: []  # Lightning would still write checkpoints/last.ckpt in the cwd
  accelerator: cpu
  devices: 1
data:
  batch_size: 4
  synth_preset: tiny
