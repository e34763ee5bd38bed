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
      # InfoNCE gives the dustbin thresholds no gradient: they stay fixed
      init_args: {learn_dustbin: false}
    loss:
      # InfoNCE, the paper's loss for L; `init_args: {assignment_weight: 0.1}`
      # adds the assignment NLL, which trains the dustbin thresholds too (with
      # the matcher's learn_dustbin: true; README, "L loss")
      class_path: sga.losses.InfoNCELoss
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 2.0e-4, weight_decay: 0.01}
    allocators: {mnn: {threshold: 0.1}, mcf: {}}
data:
  task: s2s
  batch_size: 64
