# Feature ablation (paper Table 10): f_vl + f_t + f_g, every feature (the paper's
# models). Overlay, see vl.yaml; it also turns modality dropout off, so stacked on
# demo.yaml / demo_l.yaml it is the plain model the other rows compare with.
model:
  init_args:
    modality_dropout: null
    encoder:
      init_args: {use_vl: true, use_text: true, use_size: true, learn_missing: false}
