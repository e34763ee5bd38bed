# Overlay: overfit a couple of batches (the loss must fall far below its start).
trainer:
  overfit_batches: 2
  max_epochs: 60
  accelerator: cpu
  devices: 1
  check_val_every_n_epoch: 1000
  limit_val_batches: 0
  logger: false
  enable_checkpointing: false
  callbacks:
    - class_path: sga.lit.callbacks.LossHistory
model:
  init_args:
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 1.0e-3}
data:
  batch_size: 8
  synth_preset: tiny
