# Fine-tune an F2S model on S2S (paper Appendix "S2S Results with Finetuned Model
# From F2S"): Ours H DGSA, same architecture as f2s/h_dgsa_mnn.yaml, weights started
# from a trained F2S checkpoint, then trained on the S2S pairs. Point init_from at
# the F2S run's checkpoint:
#   python -m sga.fit fit --config f2s_to_s2s_finetune.yaml \
#     --model.init_args.init_from=runs/sga/version_0/checkpoints/last.ckpt
# (null trains from scratch; --ckpt_path instead resumes an interrupted fine-tune).
# Ours L: l_f2s_to_s2s_finetune.yaml.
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
      init_args: {lr: 2.0e-4, weight_decay: 0.01}  # paper default (no FT rate given)
    allocators: {mnn: {threshold: 0.2}, mcf: {}}
    init_from: null  # path of the trained F2S AlignmentModule checkpoint
data:
  task: s2s
  batch_size: 64
