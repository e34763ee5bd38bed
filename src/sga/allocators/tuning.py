"""Allocator parameters chosen for F1 on validation. B: pairs, M/N: nodes of graph 0/1.

The paper tunes "the minimum matching score thresholds and other key parameters"
of every method with Optuna for F1 (Sec. 5.1). The appendix's MCF values (tau 0.3,
C_unm 2.0, lambda 1.0) fit the score scale of the paper's full-size model; a
matcher of another size or training budget produces another scale, and the same
values then cut its recall. So a model's allocator parameters are chosen on
validation once its weights are fixed, and stored with them in the checkpoint
(:class:`sga.lit.AlignmentModule` with ``tune_allocators``); the evaluation's
``tuned`` protocol runs the same search (:mod:`sga.pipelines.matching_eval`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch

from sga.allocators.dispatch import DEFAULT_PARAMS, allocate
from sga.metrics.accumulators import MatchingMetrics
from sga.metrics.matching import DEFAULT_EMPTY

# the search space of each allocator's parameters (MCF's K and max_iter stay the
# paper's); the paper's values are tried first
SPACE: dict[str, dict[str, tuple[float, float]]] = {
    "mnn": {"threshold": (0.01, 0.9)},
    "mcf": {"tau": (0.01, 0.9), "c_unmatched": (0.1, 5.0), "lam": (0.0, 3.0)},
}
TUNE_TRIALS = 20  # Optuna trials per allocator

Cached = Sequence[tuple[torch.Tensor, dict[str, torch.Tensor]]]


def f1_of(
    preds: Sequence[tuple[torch.Tensor, dict]], empty: str = DEFAULT_EMPTY
) -> float:
    """Mean per-sample F1 of `(matches0 [B, M], dense)` pairs (convention `empty`)."""
    m = MatchingMetrics(empty=empty)
    for pred, d in preds:
        m.update(pred, d["matches0"], d["mask0"])
    return float(m.compute()["f1"])


def allocate_cached(name: str, cached: Cached, params: dict) -> list[tuple]:
    """`(matches0, dense)` of allocator `name` with `params` on cached
    `(scores [B, M+1, N+1], dense)` batches."""
    return [
        (
            allocate(name, s, d["pos0"], d["pos1"], d["mask0"], d["mask1"], **params),
            d,
        )
        for s, d in cached
    ]


def objective_for(
    name: str, cached: Cached, empty: str = DEFAULT_EMPTY
) -> Callable[[Any], float]:
    """The Optuna objective: F1 of allocator `name` on `cached` for a trial."""
    space = SPACE[name]

    def objective(trial: Any) -> float:
        params = {k: trial.suggest_float(k, lo, hi) for k, (lo, hi) in space.items()}
        return f1_of(allocate_cached(name, cached, params), empty)

    return objective


def in_memory_study(seed: int = 0) -> Any:
    """A fresh Optuna study maximising F1 (TPE, seeded: the same search each run)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna.create_study(
        direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed)
    )


def tune(
    name: str,
    cached: Cached,
    n_trials: int = TUNE_TRIALS,
    start: dict[str, float] | None = None,
    empty: str = DEFAULT_EMPTY,
    study: Any = None,
) -> tuple[dict[str, float], float]:
    """Parameters of allocator `name` with the best F1 on `cached`, and that F1.

    Args:
        name: "mnn" or "mcf".
        cached: `(scores [B, M+1, N+1], dense)` validation batches.
        n_trials: Optuna trials (the first is `start`).
        start: the first trial (default: :data:`DEFAULT_PARAMS`, the paper's).
        empty: the F1 convention of samples with nothing to find.
        study: an Optuna study to continue (default: a fresh seeded one); trials
            it already holds count towards `n_trials`.

    Returns:
        The best parameters, completed with the untuned ones of `start`, and F1.
    """
    if name not in SPACE:
        raise ValueError(f"unknown allocator {name!r} (use one of {sorted(SPACE)})")
    if n_trials < 1:
        raise ValueError(f"n_trials must be >= 1, got {n_trials}")
    study = in_memory_study() if study is None else study
    first = {**DEFAULT_PARAMS[name], **(start or {})}
    if not study.trials:
        study.enqueue_trial({k: first[k] for k in SPACE[name]})
    remaining = max(n_trials - len(study.trials), 0)
    if remaining:
        study.optimize(objective_for(name, cached, empty), n_trials=remaining)
    return {**first, **study.best_params}, float(study.best_value)
