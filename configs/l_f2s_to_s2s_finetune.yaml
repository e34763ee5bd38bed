# Fine-tune Ours L DGSA from F2S on S2S (paper Table 11, its L row): the
# architecture, loss and allocators of f2s/l_dgsa_mnn.yaml, weights started from
# a trained F2S checkpoint of it, then trained on the S2S pairs:
#   python -m sga.fit fit --config l_f2s_to_s2s_finetune.yaml \
#     --model.init_args.init_from=runs/sga/version_0/checkpoints/last.ckpt
# The H row is f2s_to_s2s_finetune.yaml.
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
      init_args: {lr: 2.0e-4, weight_decay: 0.01}  # paper default (no FT rate given)
    allocators: {mnn: {threshold: 0.1}, mcf: {}}
    init_from: null  # path of the trained F2S AlignmentModule checkpoint (L)
data:
  task: s2s
  batch_size: 64
