# Joint training on all data (paper Appendix "Results with Model Trained with All
# Training Data"): Ours H DGSA on the F2S and S2S training pairs together; the
# validation reports every group (self, cross, open_vocab, subscan). Ours L:
# l_joint_all.yaml.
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
    allocators: {mnn: {threshold: 0.2}, mcf: {}}
data:
  task: all
  batch_size: 64
