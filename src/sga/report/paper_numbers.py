"""The paper's own numbers (OpenSGA, 2026), to print beside ours.

Transcribed from the paper's tables: ``{table: {row: (Acc, Pr, Re, F1)}}``. Row
names are the paper's; :data:`ROW_OF_METHOD` maps the names of sga's methods
(baselines as :data:`sga.pipelines.matching_eval.BASELINES` names them) to them.
"""

from __future__ import annotations

Metrics = tuple[float, float, float, float]  # Acc, Pr, Re, F1

METRIC_KEYS = ("accuracy", "precision", "recall", "f1")

# Tables 3-5: matching on the self-scan (simple), cross-scan (medium) and
# ScanNet-SG-GPT (difficult) test groups
MATCHING: dict[str, dict[str, Metrics]] = {
    "self": {
        "SG-Reg": (0.114, 0.158, 0.190, 0.172),
        "ROMAN": (0.433, 0.590, 0.484, 0.519),
        "VLM CosSim": (0.731, 0.754, 0.939, 0.811),
        "Bert CosSim": (0.512, 0.515, 0.877, 0.616),
        "VLM+Bert CosSim": (0.762, 0.766, 0.973, 0.836),
        "Ours L T-GNN + MNN": (0.589, 0.638, 0.713, 0.658),
        "Ours L DGSA + MNN": (0.820, 0.864, 0.914, 0.876),
        "Ours L DGSA + MCF": (0.838, 0.838, 0.990, 0.892),
        "Ours H FFN + MNN": (0.877, 0.890, 0.958, 0.912),
        "Ours H T-GNN + MNN": (0.748, 0.753, 0.797, 0.769),
        "Ours H DGSA + MNN": (0.897, 0.906, 0.967, 0.927),
        "Ours H DGSA + MCF": (0.899, 0.904, 0.974, 0.929),
    },
    "cross": {
        "SG-Reg": (0.027, 0.039, 0.042, 0.040),
        "ROMAN": (0.358, 0.414, 0.374, 0.380),
        "VLM CosSim": (0.540, 0.550, 0.800, 0.620),
        "Bert CosSim": (0.455, 0.458, 0.715, 0.519),
        "VLM+Bert CosSim": (0.564, 0.562, 0.876, 0.656),
        "Ours L T-GNN + MNN": (0.481, 0.499, 0.667, 0.548),
        "Ours L DGSA + MNN": (0.628, 0.653, 0.833, 0.709),
        "Ours L DGSA + MCF": (0.626, 0.626, 0.925, 0.723),
        "Ours H FFN + MNN": (0.683, 0.683, 0.860, 0.740),
        "Ours H T-GNN + MNN": (0.609, 0.585, 0.715, 0.627),
        "Ours H DGSA + MNN": (0.708, 0.711, 0.873, 0.762),
        "Ours H DGSA + MCF": (0.714, 0.709, 0.887, 0.768),
    },
    "open_vocab": {
        "SG-Reg": (0.012, 0.019, 0.033, 0.024),
        "ROMAN": (0.143, 0.187, 0.156, 0.160),
        "VLM CosSim": (0.306, 0.354, 0.504, 0.381),
        "Bert CosSim": (0.260, 0.339, 0.377, 0.306),
        "VLM+Bert CosSim": (0.356, 0.363, 0.740, 0.462),
        "Ours L T-GNN + MNN": (0.242, 0.254, 0.529, 0.232),
        "Ours L DGSA + MNN": (0.355, 0.372, 0.676, 0.422),
        "Ours L DGSA + MCF": (0.356, 0.356, 0.788, 0.466),
        "Ours H FFN + MNN": (0.394, 0.421, 0.628, 0.476),
        "Ours H T-GNN + MNN": (0.391, 0.412, 0.587, 0.458),
        "Ours H DGSA + MNN": (0.416, 0.440, 0.661, 0.500),
        "Ours H DGSA + MCF": (0.420, 0.440, 0.671, 0.503),
    },
}

# Table 10: the encoder's features, cross-scan (medium) group
FEATURES: dict[str, Metrics] = {
    "Ours L DGSA + MNN, f_vl": (0.614, 0.614, 0.921, 0.713),
    "Ours L DGSA + MNN, f_vl + f_t": (0.621, 0.621, 0.923, 0.718),
    "Ours L DGSA + MNN, f_vl + f_g": (0.620, 0.619, 0.922, 0.717),
    "Ours L DGSA + MNN, f_vl + f_t + f_g": (0.628, 0.653, 0.833, 0.709),
    "Ours H DGSA + MNN, f_vl": (0.690, 0.691, 0.875, 0.751),
    "Ours H DGSA + MNN, f_vl + f_t": (0.706, 0.706, 0.871, 0.758),
    "Ours H DGSA + MNN, f_vl + f_g": (0.695, 0.697, 0.873, 0.754),
    "Ours H DGSA + MNN, f_vl + f_t + f_g": (0.708, 0.711, 0.873, 0.762),
}

ROW_OF_METHOD = {"ROMAN-style": "ROMAN"}  # sga's baseline name -> the paper's row
