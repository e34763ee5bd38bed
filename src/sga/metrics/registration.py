"""Registration metrics of the paper: rotation / translation errors and the
registration recall at (RTE, RRE) thresholds. S: samples.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sga.data.errors import DataError

#: (RTE metres, RRE degrees) success thresholds of the paper's tables.
SUCCESS_THRESHOLDS: tuple[tuple[float, float], ...] = (
    (0.5, 5.0),
    (1.0, 10.0),
    (2.0, 15.0),
)


def rre_deg(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """Relative rotation error (degrees) between two transforms `[4, 4]`."""
    R = np.asarray(T_est, np.float64)[:3, :3].T @ np.asarray(T_gt, np.float64)[:3, :3]
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def rte_m(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """Relative translation error (metres) between two transforms `[4, 4]`."""
    d = np.asarray(T_est, np.float64)[:3, 3] - np.asarray(T_gt, np.float64)[:3, 3]
    return float(np.linalg.norm(d))


def registration_metrics(
    T_est: Sequence[np.ndarray],
    T_gt: Sequence[np.ndarray],
    times: Sequence[float] | None = None,
    thresholds: Sequence[tuple[float, float]] = SUCCESS_THRESHOLDS,
) -> dict[str, float]:
    """Success rate, and mean RRE/RTE of the successes, per (RTE, RRE) threshold.

    Returns:
        keys `sr@{rte}m_{rre}deg`, `rre@...`, `rte@...` (NaN where no success),
        `time_s` (mean, when `times` is given) and `n`.
    """
    if len(T_est) != len(T_gt):
        raise DataError(
            f"{len(T_est)} estimates for {len(T_gt)} ground truths", field="T_gt"
        )
    rre = np.array([rre_deg(a, b) for a, b in zip(T_est, T_gt, strict=True)])
    rte = np.array([rte_m(a, b) for a, b in zip(T_est, T_gt, strict=True)])
    out: dict[str, float] = {"n": float(len(rre))}
    for t_thr, r_thr in thresholds:
        key = f"{t_thr:g}m_{r_thr:g}deg"
        ok = (rte <= t_thr) & (rre <= r_thr)
        out[f"sr@{key}"] = float(ok.mean()) if len(ok) else 0.0
        out[f"rre@{key}"] = float(rre[ok].mean()) if ok.any() else float("nan")
        out[f"rte@{key}"] = float(rte[ok].mean()) if ok.any() else float("nan")
    if times is not None:
        out["time_s"] = float(np.mean(times)) if len(times) else 0.0
    return out
