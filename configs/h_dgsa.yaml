# The high-performance default, the paper's Final model: Ours H DGSA + MCF on F2S
# (see f2s/ and s2s/ for every variant of the paper's ablation table). MCF is the
# first allocator: val/f1 (monitored) and the Aligner's default are MCF's; MNN is
# logged beside it as val/mnn/....
seed_everything: 0
trainer: _base/trainer.yaml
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
  task: f2s
  batch_size: 64
