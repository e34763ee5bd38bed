# Feature ablation (paper Table 10): f_vl + f_g (box size; no text). Overlay, see vl.yaml.
model:
  init_args:
    modality_dropout: null
    encoder:
      init_args: {use_vl: true, use_text: false, use_size: true, learn_missing: false}
