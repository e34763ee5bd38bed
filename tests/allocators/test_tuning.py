"""Allocator parameters chosen for F1 on validation (sga.allocators.tuning)."""

from __future__ import annotations

import pytest
import torch

from sga.allocators.dispatch import DEFAULT_PARAMS
from sga.allocators.tuning import SPACE, f1_of, in_memory_study, tune


def _cached(p_true: float, p_false: float, b: int = 4, n: int = 5) -> list:
    """Batches `(scores [B, n+1, n+1], dense)` whose truth is the diagonal."""
    s = torch.full((b, n + 1, n + 1), p_false)
    s[:, torch.arange(n), torch.arange(n)] = p_true
    pos = torch.rand(b, n, 3, generator=torch.Generator().manual_seed(0))
    dense = {
        "pos0": pos,
        "pos1": pos.clone(),  # the same geometry: MCF's penalty is 0 on the truth
        "mask0": torch.ones(b, n, dtype=torch.bool),
        "mask1": torch.ones(b, n, dtype=torch.bool),
        "matches0": torch.arange(n).repeat(b, 1),
    }
    return [(s, dense)] * 2


@pytest.mark.parametrize("name", ["mnn", "mcf"])
def test_the_search_leaves_a_start_that_finds_nothing(name) -> None:
    # true matches at 0.6, false at 0.01: a start at 0.95 matches nothing (F1 0),
    # most of the space finds every match (F1 1)
    cached = _cached(0.6, 0.01)
    start = {"threshold": 0.95} if name == "mnn" else {"tau": 0.95}
    key = next(iter(start))
    before = f1_of(
        [(torch.full((4, 5), -1), d) for _, d in cached]  # what 0.95 predicts
    )
    # optuna says the start lies outside the searched range, as it does
    with pytest.warns(UserWarning, match="out of range for distribution"):
        params, f1 = tune(name, cached, n_trials=10, start=start)
    assert before == 0.0 and f1 == 1.0
    assert params[key] < 0.6  # below the true scores
    assert set(params) == set(DEFAULT_PARAMS[name])  # completed with the rest
    with pytest.warns(UserWarning, match="out of range for distribution"):
        again, _ = tune(name, cached, n_trials=10, start=start)
    assert again == params  # seeded: the same search each run


def test_the_start_is_the_first_trial_and_kept_when_best() -> None:
    cached = _cached(0.9, 0.01)  # the paper's values already give F1 1
    study = in_memory_study()
    params, f1 = tune("mcf", cached, n_trials=3, study=study)
    assert f1 == 1.0
    assert study.trials[0].params == {k: DEFAULT_PARAMS["mcf"][k] for k in SPACE["mcf"]}
    assert params == DEFAULT_PARAMS["mcf"]  # ties keep the first (best) trial


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown allocator"):
        tune("hungarian", _cached(0.9, 0.1))
    with pytest.raises(ValueError, match="n_trials"):
        tune("mnn", _cached(0.9, 0.1), n_trials=0)
