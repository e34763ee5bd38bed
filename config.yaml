# lightning.pytorch==2.6.6
seed_everything: 0
trainer:
  accelerator: auto
  strategy: auto
  devices: 1
  num_nodes: 1
  precision: null
  logger: false
  callbacks: null
  fast_dev_run: false
  max_epochs: 1
  min_epochs: null
  max_steps: -1
  min_steps: null
  max_time: null
  limit_train_batches: 60
  limit_val_batches: 0
  limit_test_batches: null
  limit_predict_batches: null
  overfit_batches: 0.0
  val_check_interval: null
  check_val_every_n_epoch: 1
  num_sanity_val_steps: null
  log_every_n_steps: 10
  enable_checkpointing: false
  enable_progress_bar: null
  enable_model_summary: null
  accumulate_grad_batches: 1
  gradient_clip_val: 1.0
  gradient_clip_algorithm: null
  deterministic: null
  benchmark: null
  inference_mode: true
  use_distributed_sampler: true
  profiler: null
  detect_anomaly: false
  barebones: false
  plugins: null
  sync_batchnorm: false
  reload_dataloaders_every_n_epochs: 0
  default_root_dir: null
  enable_autolog_hparams: true
  model_registry: null
model:
  class_path: sga.lit.AlignmentModule
  init_args:
    encoder:
      class_path: sga.models.DGSAEncoder
      init_args:
        use_vl: true
        use_text: true
        use_size: true
        width: 128
        out_dim: 128
        size_hidden: 64
        heads: 8
        layers: 2
        dropout: 0.1
        pe_dim: 32
        pe_scale: 10.0
        learn_missing: true
    matcher:
      class_path: sga.models.LightGlue3D
      init_args:
        layers: 3
        heads: 4
        input_dim: null
        adaptive_depth: false
        depth_confidence: 0.95
        pos_gamma: 1.0
        zero_shot_prior: true
        prior_init: 30.0
        dustbins: matchability
    loss:
      class_path: sga.losses.AssignmentNLLLoss
      init_args:
        nll_balancing: 0.5
        deep_supervision: true
        gamma: 1.0
        share_columns: true
        confidence_weight: 1.0
    optimizer:
      class_path: torch.optim.AdamW
      init_args:
        lr: 0.0005
        betas:
        - 0.9
        - 0.999
        eps: 1.0e-08
        weight_decay: 0.01
        amsgrad: false
        maximize: false
        foreach: null
        capturable: false
        differentiable: false
        fused: null
    scheduler: null
    allocators:
      mnn:
        threshold: 0.2
      mcf: {}
    init_from: null
    modality_dropout:
      vl: 0.3
      text: 0.1
data:
  root: null
  task: f2s
  batch_size: 32
  num_workers: 0
  persistent_workers: false
  pin_memory: false
  k: 4
  max_dist: 3.0
  vl_dim: 256
  text_dim: 384
  cache_dir: null
  synth_preset: default
  synth_layout: null
  synth_seed: 0
  val_fraction: 0.1
  max_train_pairs: null
  max_eval_pairs: null
  seed: 0
ckpt_path: null
weights_only: null
