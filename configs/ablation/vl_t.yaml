# Feature ablation (paper Table 10): f_vl + f_t (no box size). Overlay, see vl.yaml.
model:
  init_args:
    modality_dropout: null
    encoder:
      init_args: {use_vl: true, use_text: true, use_size: false, learn_missing: false}
