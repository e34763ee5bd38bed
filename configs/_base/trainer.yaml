# Trainer shared by every variant (paper: 10 epochs, AdamW 2e-4, batch 64).
max_epochs: 10
accelerator: auto
devices: auto
strategy: auto
num_nodes: 1
log_every_n_steps: 20
gradient_clip_val: 1.0
deterministic: false
logger:
  - class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: sga
  - class_path: sga.lit.loggers.WandbLogger
    init_args:
      project: sga
      save_dir: runs
callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      monitor: val/f1
      mode: max
      save_last: true
      filename: "best-{epoch:02d}"
