# The L counterpart of demo.yaml: Ours L DGSA (cosine matcher + dustbin, trained
# with InfoNCE, the paper's loss for L) narrowed like the demo (width 128, 2 DGSA
# layers, 3 epochs on the default synthetic set), with modality dropout. Used by
# `python bench/bench_variants.py l_loss` (InfoNCE vs InfoNCE + assignment NLL).
# The full-size L models are f2s/l_*.yaml.
seed_everything: 0
trainer:
  max_epochs: 3
  accelerator: auto
  devices: 1
  log_every_n_steps: 10
  gradient_clip_val: 1.0
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs, name: demo_l}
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
      class_path: sga.models.CosineMatcher
      # InfoNCE gives the dustbin thresholds no gradient: they stay fixed
      init_args: {learn_dustbin: false}
    loss:
      class_path: sga.losses.InfoNCELoss
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 5.0e-4, weight_decay: 0.01}
    allocators: {mnn: {threshold: 0.1}, mcf: {}}
    modality_dropout: {vl: 0.3, text: 0.1}
data:
  task: f2s
  batch_size: 32
