# Ours H T-GNN + MNN at demo scale: overlay on demo.yaml (python -m sga.experiments,
# Tables 3-5). SG-Reg's encoder in place of DGSA, as wide and deep as the demo's.
model:
  init_args:
    encoder:
      class_path: sga.models.TGNNEncoder
      init_args:
        {heads: 8, layers: 2, dropout: 0.1, width: 128, out_dim: 128, learn_missing: true}
