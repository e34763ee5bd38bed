# Ours H FFN + MNN at demo scale: overlay on demo.yaml (python -m sga.experiments,
# Tables 3-5). The encoder without neighbours, as wide as the demo's.
model:
  init_args:
    encoder:
      class_path: sga.models.FFNEncoder
      init_args: {dropout: 0.1, width: 128, out_dim: 128, learn_missing: true}
