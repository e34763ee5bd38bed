"""The chance estimate of the consistency graph: its batched form (every shuffle
of B at once) equals one shuffle at a time, the loop it replaced."""

from __future__ import annotations

import numpy as np
import pytest

from sga.geometry.consistency import (
    CHANCE_ROUNDS,
    CHANCE_SMALL,
    CHANCE_STARTS,
    chance_consistent,
    consistency,
    consistent_sets,
)


def chance_one_at_a_time(pos0, pos1, pairs, tol, scores, upright):
    """The reference: one consistency graph and one clique search per shuffle."""
    if len(pairs) < 3 or len(pos1) < 2:
        return 0
    rng = np.random.default_rng([len(pos0), len(pos1), len(pairs)])
    best = 0
    for _ in range(CHANCE_ROUNDS * (4 if len(pairs) < CHANCE_SMALL else 1)):
        shuffled = pos1[rng.permutation(len(pos1))]
        ok = consistency(pos0, shuffled, pairs, tol, upright)
        best = max(best, len(consistent_sets(ok, scores, CHANCE_STARTS)[0]))
    return best


def problem(rng: np.random.Generator, c: int):
    n0, n1 = int(rng.integers(2, 30)), int(rng.integers(2, 40))
    pos0 = rng.uniform(0, 5, (n0, 3))
    pos1 = rng.uniform(0, 5, (n1, 3))
    pairs = np.stack([rng.integers(0, n0, c), rng.integers(0, n1, c)], axis=1)
    pairs = np.unique(pairs, axis=0)
    tol = rng.uniform(0.05, 0.6, len(pairs))
    scores = rng.uniform(0, 1, len(pairs))
    return pos0, pos1, pairs, tol, scores


@pytest.mark.parametrize("upright", [False, True])
def test_the_batched_chance_equals_one_shuffle_at_a_time(upright):
    rng = np.random.default_rng(7)
    for k in range(300):
        c = int(rng.integers(0, 140)) if k < 290 else int(rng.integers(201, 260))
        args = problem(rng, c)
        assert chance_consistent(*args, upright) == chance_one_at_a_time(*args, upright)


def test_the_batched_consistency_is_each_placement_s():
    rng = np.random.default_rng(1)
    pos0, pos1, pairs, tol, _ = problem(rng, 50)
    stack = np.stack([pos1[rng.permutation(len(pos1))] for _ in range(4)])
    for upright in (False, True):
        got = consistency(pos0, stack, pairs, tol, upright)
        assert got.shape == (4, len(pairs), len(pairs))
        for r in range(4):
            want = consistency(pos0, stack[r], pairs, tol, upright)
            np.testing.assert_array_equal(got[r], want)


def greedy_one_walk_at_a_time(ok, w, u, starts):
    """The reference: the greedy cliques walked in Python, as first written."""
    order = np.lexsort((np.arange(len(ok)), -np.round(u, 12)))
    found = {}
    for s in order[: max(1, starts)]:
        chosen, member = [s], ok[s].copy()
        for t in order[member[order]]:
            if member[t]:
                chosen.append(t)
                member &= ok[t]
        key = tuple(sorted(int(x) for x in chosen))
        found.setdefault(key, float(w[list(key)].sum()))
    return [k for k, _ in sorted(found.items(), key=lambda kv: (-kv[1], kv[0]))]


def test_the_compiled_greedy_cliques_equal_the_walks_in_python(monkeypatch):
    """Both walks, numpy's (the first COMPILE_AFTER searches) and numba's."""
    from sga.geometry import consistency as module
    from sga.geometry.consistency import _greedy_cliques, _perron

    assert module._compiled_walks() is not module._numpy_walks  # numba is there

    rng = np.random.default_rng(3)
    for k in range(2000):
        pos0, pos1, pairs, tol, scores = problem(rng, int(rng.integers(1, 120)))
        ok = consistency(pos0, pos1, pairs, tol, upright=bool(k % 2))
        w = np.clip(scores, 1e-6, None)
        u = _perron(ok, w)[0] if k % 3 else rng.integers(0, 3, len(w)) * 1.0  # ties
        starts = int(rng.integers(1, 40))
        monkeypatch.setattr(module, "COMPILE_AFTER", 0 if k % 2 else 10**9)
        got = [tuple(c.tolist()) for c in _greedy_cliques(ok, w, u, starts)]
        assert got == greedy_one_walk_at_a_time(ok, w, u, starts)


def best_hypothesis_one_pose_at_a_time(pos0, pos1, pairs, tol, scores, upright):
    """The reference: each clique's pose fitted, then scored on its own."""
    from sga.geometry.rigid import apply, kabsch, kabsch_upright

    ok = consistency(pos0, pos1, pairs, tol, upright)
    sets = consistent_sets(ok, scores, 32)
    fit = kabsch_upright if upright else kabsch
    best, best_score = sets[0], -1.0
    for c in sets:
        if len(c) < 3:
            continue
        T = fit(pos0[pairs[c, 0]], pos1[pairs[c, 1]], 1.0 / tol[c] ** 2)
        r = np.linalg.norm(apply(T, pos0[pairs[:, 0]]) - pos1[pairs[:, 1]], axis=1)
        s = np.clip(1.0 - (r / tol) ** 2, 0.0, None)
        node = np.zeros(len(pos0))
        np.maximum.at(node, pairs[:, 0], s)
        if float(node.sum()) > best_score + 1e-9:
            best, best_score = c, float(node.sum())
    return best


@pytest.mark.parametrize("upright", [False, True])
def test_the_poses_scored_at_once_choose_the_clique_of_one_at_a_time(upright):
    from sga.geometry.consistency import best_hypothesis

    rng = np.random.default_rng(11)
    for _ in range(500):
        pos0, pos1, pairs, tol, scores = problem(rng, int(rng.integers(0, 120)))
        if len(pairs) == 0:
            continue
        got = best_hypothesis(pos0, pos1, pairs, tol, scores, upright)
        want = best_hypothesis_one_pose_at_a_time(
            pos0, pos1, pairs, tol, scores, upright
        )
        np.testing.assert_array_equal(got, want)
