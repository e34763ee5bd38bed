# Joint training of Ours L DGSA on all data (paper Table 12, its L row): the F2S
# and S2S training pairs together, validated on every group. The H row is
# joint_all.yaml.
seed_everything: 0
trainer: _base/trainer.yaml
model:
  class_path: sga.lit.AlignmentModule
  init_args:
    encoder:
      class_path: sga.models.DGSAEncoder
      init_args: {heads: 8, layers: 4, dropout: 0.1, width: 512, out_dim: 512}
    matcher:
      class_path: sga.models.CosineMatcher
      # InfoNCE gives the dustbin thresholds no gradient: they stay fixed
      init_args: {learn_dustbin: false}
    loss:
      class_path: sga.losses.InfoNCELoss
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 2.0e-4, weight_decay: 0.01}
    allocators: {mnn: {threshold: 0.1}, mcf: {}}
data:
  task: all
  batch_size: 64
