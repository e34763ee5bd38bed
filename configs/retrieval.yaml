# Global scene retrieval (paper "Global scene embeddings", Tables 6-7): the DGSA
# encoder of Ours H/L + a CLS token over a 2-layer, 8-head self-attention module,
# trained on F2S pairs with the hardest-negative triplet loss (frame graph = anchor,
# its scan graph = positive). Start from a trained alignment model's encoder with
#   --model.init_args.init_from=runs/.../last.ckpt  [--model.init_args.freeze_encoder=true]
# Evaluate (Tables 6 and 7) with
#   python -m sga.evaluate_retrieval --align-ckpt A.ckpt --retrieval-ckpt R.ckpt --out DIR
seed_everything: 0
trainer:
  max_epochs: 10
  accelerator: auto
  devices: auto
  strategy: auto
  num_nodes: 1
  log_every_n_steps: 20
  gradient_clip_val: 1.0
  deterministic: false
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs, name: retrieval}
    - class_path: sga.lit.loggers.WandbLogger
      init_args: {project: sga, save_dir: runs, name: retrieval}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        monitor: val/recall@1
        mode: max
        save_last: true
        filename: "best-{epoch:02d}"
model:
  class_path: sga.lit.RetrievalModule
  init_args:
    encoder:
      class_path: sga.models.DGSAEncoder
      init_args: {heads: 8, layers: 4, dropout: 0.1, width: 512, out_dim: 512}
    embedding:
      class_path: sga.models.SceneEmbedding
      init_args: {dim: 512, heads: 8, layers: 2, dropout: 0.1}
    loss:
      class_path: sga.losses.TripletLoss
      init_args: {margin: 0.5}
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 2.0e-4, weight_decay: 0.01}
    init_from: null  # path of a trained AlignmentModule checkpoint (its encoder)
    freeze_encoder: false
    level: room  # the scans of a room are one scene (see RetrievalModule)
data:
  task: f2s
  batch_size: 64
