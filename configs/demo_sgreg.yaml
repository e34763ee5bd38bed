# The SG-Reg-style baseline (f2s/sgreg.yaml) narrowed like the demo (width 128,
# 2 T-GNN layers, 3 epochs on the default synthetic set), so that its row sits
# beside the demo's: `python -m sga.fit fit --config demo_sgreg.yaml`, then
# `python -m sga.evaluate --ckpt runs/demo/.../best-epoch=02.ckpt --ckpt
# runs/demo_sgreg/.../best-epoch=02.ckpt`. The full-size one is f2s/sgreg.yaml.
seed_everything: 0
trainer:
  max_epochs: 3
  accelerator: auto
  devices: 1
  log_every_n_steps: 10
  gradient_clip_val: 1.0
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs, name: demo_sgreg}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {monitor: val/f1, mode: max, save_last: true, filename: "best-{epoch:02d}"}
model:
  class_path: sga.lit.AlignmentModule
  init_args:
    encoder:
      class_path: sga.models.TGNNEncoder
      init_args:
        {heads: 8, layers: 2, dropout: 0.1, width: 128, out_dim: 128, use_vl: false}
    matcher:
      class_path: sga.models.OptimalTransportMatcher
      init_args: {iters: 100}
    loss:
      class_path: sga.losses.AssignmentNLLLoss
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 5.0e-4, weight_decay: 0.01}
    allocators: {mnn: {threshold: 0.2}, mcf: {}}
data:
  task: f2s
  batch_size: 32
