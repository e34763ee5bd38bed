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

# Table 8: subscan-to-subscan (S2S) matching, MNN only
S2S_MATCHING: dict[str, Metrics] = {
    "SG-Reg": (0.056, 0.171, 0.078, 0.107),
    "ROMAN": (0.430, 0.505, 0.268, 0.336),
    "VLM CosSim": (0.461, 0.370, 0.906, 0.502),
    "Bert CosSim": (0.535, 0.382, 0.751, 0.477),
    "VLM+Bert CosSim": (0.518, 0.400, 0.898, 0.530),
    "Ours L T-GNN + MNN": (0.642, 0.502, 0.713, 0.568),
    "Ours L DGSA + MNN": (0.628, 0.490, 0.696, 0.554),
    "Ours H FFN + MNN": (0.677, 0.565, 0.592, 0.556),
    "Ours H T-GNN + MNN": (0.667, 0.525, 0.732, 0.592),
    "Ours H DGSA + MNN": (0.681, 0.547, 0.684, 0.589),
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

# Table 6: Recall@K of the CLS global embedding (test scenes, one graph each)
RETRIEVAL_AT_K: dict[str, dict[int, float]] = {
    "Ours L": {1: 0.63, 5: 0.89, 10: 0.95, 20: 0.98},
    "Ours H": {1: 0.63, 5: 0.88, 10: 0.95, 20: 0.98},
}

# Table 7: Recall@1 and time per query (s, the paper's GPU) of retrieval by
# matching every candidate (baseline) or the CLS Top-K reranked, cross-scan set
RERANK: dict[str, tuple[float, float]] = {
    "Ours L + baseline": (0.64, 0.057),
    "Ours L + Top 5 + direct rerank": (0.60, 0.004),
    "Ours L + Top 10 + direct rerank": (0.64, 0.011),
    "Ours L + Top 20 + direct rerank": (0.68, 0.015),
    "Ours L + Top 5 + weighted rerank": (0.62, 0.005),
    "Ours L + Top 10 + weighted rerank": (0.66, 0.011),
    "Ours L + Top 20 + weighted rerank": (0.69, 0.015),
    "Ours H + baseline": (0.58, 0.835),
    "Ours H + Top 5 + direct rerank": (0.67, 0.048),
    "Ours H + Top 10 + direct rerank": (0.67, 0.091),
    "Ours H + Top 20 + direct rerank": (0.66, 0.181),
    "Ours H + Top 5 + weighted rerank": (0.71, 0.048),
    "Ours H + Top 10 + weighted rerank": (0.73, 0.091),
    "Ours H + Top 20 + weighted rerank": (0.74, 0.181),
}

# Table 9: quality of the cross-scan registration (scan -> scan _00) at each
# distance threshold (m): fitness, RMSE (cm) and overlap ratio, mean and median
SCAN_REGISTRATION: dict[float, dict[str, tuple[float, float]]] = {
    0.05: {
        "fitness": (0.750, 0.798),
        "rmse_cm": (2.29, 2.30),
        "overlap": (0.800, 0.840),
    },
    0.10: {
        "fitness": (0.844, 0.899),
        "rmse_cm": (3.21, 3.10),
        "overlap": (0.898, 0.938),
    },
}

# Tables 13-14: point-cloud registration, per (RTE, RRE) threshold of
# sga.metrics.registration.SUCCESS_THRESHOLDS (0.5 m / 5°, 1 m / 10°, 2 m / 15°):
# (SR, mean RRE deg, mean RTE m of the successes), then the time (s) per pair
Registration = tuple[tuple[float, float, float], ...]
REGISTRATION_F2S: dict[str, tuple[Registration, float]] = {
    "Global Points": (
        ((0.001, 3.22, 0.094), (0.002, 6.55, 0.365), (0.004, 8.27, 0.583)),
        4.55,
    ),
    "Global FPFH": (
        ((0.129, 1.91, 0.076), (0.148, 2.52, 0.107), (0.159, 3.07, 0.165)),
        4.48,
    ),
    "One2One GeoTrans": (
        ((0.016, 3.52, 0.165), (0.057, 6.41, 0.231), (0.095, 8.84, 0.303)),
        2.73,
    ),
    "One2One FPFH": (
        ((0.029, 3.52, 0.163), (0.107, 6.50, 0.224), (0.188, 9.01, 0.288)),
        1.50,
    ),
    "Cropped FPFH": (
        ((0.201, 1.97, 0.078), (0.227, 2.52, 0.107), (0.242, 3.00, 0.163)),
        0.52,
    ),
}
REGISTRATION_S2S: dict[str, tuple[Registration, float]] = {
    "Global Points": (
        ((0.184, 2.02, 0.164), (0.246, 3.10, 0.292), (0.305, 4.16, 0.492)),
        1.23,
    ),
    "Global FPFH": (
        ((0.301, 2.12, 0.145), (0.372, 2.78, 0.222), (0.402, 3.36, 0.281)),
        3.43,
    ),
    "One2One GeoTrans": (
        ((0.125, 2.96, 0.204), (0.181, 4.07, 0.267), (0.204, 4.94, 0.328)),
        2.04,
    ),
    "One2One FPFH": (
        ((0.261, 3.00, 0.222), (0.400, 4.24, 0.297), (0.446, 5.03, 0.361)),
        1.71,
    ),
    "Cropped FPFH": (
        ((0.297, 2.04, 0.158), (0.355, 2.70, 0.217), (0.391, 3.41, 0.285)),
        2.40,
    ),
}

# Table 11: S2S matching of the F2S models fine-tuned on S2S (the gain is over
# Table 8's row of the same name)
S2S_FINETUNED: dict[str, Metrics] = {
    "Ours L DGSA + MNN": (0.660, 0.523, 0.753, 0.597),
    "Ours H DGSA + MNN": (0.705, 0.571, 0.760, 0.633),
}

# Table 12: the models trained on all training data (F2S of both label sets and
# S2S), per test group (the gain is over Tables 3-5 and 8)
JOINT: dict[str, dict[str, Metrics]] = {
    "Ours L DGSA + MCF": {
        "self": (0.826, 0.826, 0.989, 0.884),
        "cross": (0.621, 0.621, 0.925, 0.719),
        "open_vocab": (0.376, 0.376, 0.806, 0.487),
    },
    "Ours L DGSA + MNN": {"subscan": (0.662, 0.527, 0.742, 0.596)},
    "Ours H DGSA + MCF": {
        "self": (0.858, 0.884, 0.937, 0.897),
        "cross": (0.688, 0.695, 0.840, 0.738),
        "open_vocab": (0.447, 0.480, 0.644, 0.522),
    },
    "Ours H DGSA + MNN": {"subscan": (0.718, 0.592, 0.755, 0.645)},
}

ROW_OF_METHOD = {"ROMAN-style": "ROMAN"}  # sga's baseline name -> the paper's row
