# Global scene retrieval at demo scale (Tables 6-7 of `python -m sga.experiments
# run 06 07 --scale demo`): the CLS module of retrieval.yaml (2 layers, 8 heads,
# hardest-negative triplet loss) on the demo models' encoder (width 128, 2 DGSA
# layers, learn_missing), started from a trained demo checkpoint and frozen, so
# only the embedding trains:
#   --model.init_args.init_from runs/.../best.ckpt
# The full-size version is retrieval.yaml.
seed_everything: 0
trainer:
  max_epochs: 3
  accelerator: auto
  devices: 1
  log_every_n_steps: 20
  gradient_clip_val: 1.0
  logger:
    - class_path: lightning.pytorch.loggers.CSVLogger
      init_args: {save_dir: runs, name: demo_retrieval}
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
      init_args:
        {heads: 8, layers: 2, dropout: 0.1, width: 128, out_dim: 128, learn_missing: true}
    embedding:
      class_path: sga.models.SceneEmbedding
      init_args: {dim: 128, heads: 8, layers: 2, dropout: 0.1}
    loss:
      class_path: sga.losses.TripletLoss
      init_args: {margin: 0.5}
    optimizer:
      class_path: torch.optim.AdamW
      init_args: {lr: 5.0e-4, weight_decay: 0.01}
    init_from: null
    freeze_encoder: true
    level: room
data:
  task: f2s
  batch_size: 64
