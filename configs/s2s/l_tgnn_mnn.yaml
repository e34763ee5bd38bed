# Ours L T-GNN + MNN on S2S (paper Table "Ablation Variants").
# Matcher L (cosine + dustbin); the first allocator, MNN, is logged as val/<group>/... and monitored (val/f1), MCF as val/mcf/<group>/....
seed_everything: 0
trainer: ../_base/trainer.yaml
model:
  class_path: sga.lit.AlignmentModule
  init_args:
    encoder:
      class_path: sga.models.TGNNEncoder
      init_args: {heads: 8, layers: 4, dropout: 0.1, width: 512, out_dim: 512}
    matcher:
      class_path: sga.models.CosineMatcher
    loss:
      # InfoNCE as in the paper; the small assignment-NLL term is what trains the
      # learnable dustbin scores (InfoNCE alone never sees them).
      class_path: sga.losses.InfoNCELoss
      init_args: {assignment_weight: 0.1}
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 2.0e-4, weight_decay: 0.01}
    allocators: {mnn: {threshold: 0.1}, mcf: {}}
data:
  task: s2s
  batch_size: 64
