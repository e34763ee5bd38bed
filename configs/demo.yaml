# The `make demo` run: Ours H DGSA + MCF, narrowed to fit a few minutes on two
# CPU cores (width 128, 3 matcher layers, 3 epochs on the default synthetic set),
# with LightGlue3D's zero-shot prior on (README, "Implementation notes") and
# modality dropout: 30 % of the training pairs lose their VL features, 10 % their
# text, so one checkpoint serves graphs with and without visual features.
# The full-size model of the paper is h_dgsa.yaml.
seed_everything: 0
trainer:
  max_epochs: 3
  accelerator: auto
  devices: 1
  log_every_n_steps: 10
  gradient_clip_val: 1.0
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs, name: demo}
    - class_path: sga.lit.loggers.WandbLogger
      init_args: {project: sga, save_dir: runs, name: demo}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {monitor: val/f1, mode: max, save_last: true, filename: "best-{epoch:02d}"}
model:
  class_path: sga.lit.AlignmentModule
  init_args:
    encoder:
      class_path: sga.models.DGSAEncoder
      init_args:
        {heads: 8, layers: 2, dropout: 0.1, width: 128, out_dim: 128, learn_missing: true}
    matcher:
      class_path: sga.models.LightGlue3D
      init_args: {layers: 3, heads: 4, zero_shot_prior: true}
    loss:
      class_path: sga.losses.AssignmentNLLLoss
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 5.0e-4, weight_decay: 0.01}
    allocators: {mcf: {}, mnn: {threshold: 0.2}}
    modality_dropout: {vl: 0.3, text: 0.1}
data:
  task: f2s
  batch_size: 32
