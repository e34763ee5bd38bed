# Feature ablation (paper Table 10), overlay on any model config:
#   python -m sga.fit fit --config f2s/l_dgsa_mnn.yaml --config ablation/vl.yaml
# f_vl only: the encoder reads the VLM embedding, neither the SBERT text
# embedding nor the box size (positions still drive DGSA's geometry).
model:
  init_args:
    modality_dropout: null
    encoder:
      init_args: {use_vl: true, use_text: false, use_size: false, learn_missing: false}
