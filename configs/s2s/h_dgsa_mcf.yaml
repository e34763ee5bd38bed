# Ours H DGSA + MCF on S2S (paper Table "Ablation Variants").
# Matcher H (LightGlue3D); the first allocator, MCF, is logged as val/<group>/... and monitored (val/f1), MNN as val/mnn/<group>/....
seed_everything: 0
trainer: ../_base/trainer.yaml
model:
  class_path: sga.lit.AlignmentModule
  init_args:
    encoder:
      class_path: sga.models.DGSAEncoder
      init_args: {heads: 8, layers: 4, dropout: 0.1, width: 512, out_dim: 512}
    matcher:
      class_path: sga.models.LightGlue3D
      init_args: {layers: 9, heads: 4}
    loss:
      class_path: sga.losses.AssignmentNLLLoss
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 2.0e-4, weight_decay: 0.01}
    allocators: {mcf: {}, mnn: {threshold: 0.2}}
data:
  task: s2s
  batch_size: 64
