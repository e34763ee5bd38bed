# SG-Reg-style learned baseline on S2S (the paper's "SG-Reg" row), written here
# from SG-Reg's published description: its node encoder (BERT label embedding +
# box + SG-Reg's triplet GNN over the box centres; no VL features) and its
# node-matching head (dot-product scores + learnable-dustbin optimal transport,
# SuperGlue's Sinkhorn), trained with the assignment NLL. SG-Reg's point-cloud
# shape branch is left out: ScanNet-SG pairs carry no per-object points.
# Evaluate it beside ours with `python -m sga.evaluate --ckpt OURS --ckpt THIS`.
seed_everything: 0
trainer: ../_base/trainer.yaml
model:
  class_path: sga.lit.AlignmentModule
  init_args:
    encoder:
      class_path: sga.models.TGNNEncoder
      init_args:
        {heads: 8, layers: 4, dropout: 0.1, width: 512, out_dim: 512, use_vl: false}
    matcher:
      class_path: sga.models.OptimalTransportMatcher
      init_args: {iters: 100}
    loss:
      class_path: sga.losses.AssignmentNLLLoss
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 2.0e-4, weight_decay: 0.01}
    allocators: {mnn: {threshold: 0.2}, mcf: {}}
data:
  task: s2s
  batch_size: 64
