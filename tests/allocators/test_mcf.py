"""MCF allocator: hand-made cases and the fast solver == networkx reference oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import sga.allocators.flow as flow
from sga.allocators import COST_SCALE, mcf, mcf_networkx, mcf_single, tiebreak_priority

LINE0 = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])


def test_many_to_one_unlimited_and_capacity_one_forces_one_to_one() -> None:
    p = np.array([[0.9, 0.5, 0.0], [0.8, 0.6, 0.0], [0.7, 0.0, 0.0]])
    pos = np.zeros((3, 3))  # no geometry
    assert mcf_single(p, pos, pos).tolist() == [0, 0, 0]
    assert mcf_networkx(p, pos, pos).tolist() == [0, 0, 0]
    # cap 1 (costs -log P, C_unm = 2): {0: 0, 1: 1, 2: -1} = .11 + .51 + 2 = 2.62
    # beats {0: -1, 1: 1, 2: 0} = 2 + .51 + .36 = 2.87 and {0: 1, 1: -1, 2: 0} = 3.05
    assert mcf_single(p, pos, pos, cap_max=1).tolist() == [0, 1, -1]
    assert mcf_networkx(p, pos, pos, cap_max=1).tolist() == [0, 1, -1]
    assert mcf_single(p, pos, pos, cap_max=2).tolist() == [0, 1, 0]
    assert mcf_single(p, pos, pos, cap_max=0).tolist() == [-1, -1, -1]


def test_penalty_kicks_out_geometrically_inconsistent_match() -> None:
    pos1 = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3.5, 0, 0]])
    p = np.array(
        [[0.9, 0.0, 0.0, 0.0], [0.0, 0.9, 0.0, 0.0], [0.0, 0.0, 0.5, 0.6]]
    )  # node 2 prefers the far twin 3 on scores alone (-log: .51 < .69)
    for f in (mcf_single, mcf_networkx):
        assert f(p, LINE0, pos1, max_iter=1).tolist() == [0, 1, 3]
        # iteration 2: pen(2, 3) = max(|2 - 3.5|, |1 - 2.5|) = 1.5 -> .51 + 1.5 > .69
        # of pen(2, 2) = 0; nodes 0 and 1 pay 1.5 but stay below C_unm = 2
        assert f(p, LINE0, pos1, max_iter=2).tolist() == [0, 1, 2]
        assert f(p, LINE0, pos1).tolist() == [0, 1, 2]
        assert f(p, LINE0, pos1, lam=0.0).tolist() == [0, 1, 3]  # no penalty
    # a gross outlier (x = 10) penalises everyone: nodes 0 and 1 drop out in
    # iteration 2 ([-1, -1, 2]) and iteration 3 is iteration 1 again ([0, 1, 3]):
    # a cycle. Its own cost: [0, 1, 3] pays .11 + 8 + .11 + 7 + .51 + 8 (pen
    # against itself), [-1, -1, 2] pays 2 + 2 + .69 (no other match): the latter
    far = pos1.copy()
    far[3, 0] = 10.0
    for f in (mcf_single, mcf_networkx):
        for max_iter in (3, 4, 5, 6):  # no parity: the cycle is detected
            assert f(p, LINE0, far, max_iter=max_iter).tolist() == [-1, -1, 2]
        assert f(p, LINE0, far, max_iter=1).tolist() == [0, 1, 3]  # cut short


def test_repeated_state_stops_with_the_cheaper_state(solver) -> None:
    # two rows 3 m apart on one column: both match (no penalty yet), then the
    # penalty |3 - 0| = 3 sends both to the sink, then both match again, ...
    p = np.array([[0.9], [0.9]])
    pos0 = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    pos1 = np.zeros((1, 3))
    # own costs: [0, 0] = 2 (-log .9 + 3) = 6.2 > [-1, -1] = 2 C_unm = 4
    for max_iter in (2, 3, 4, 5, 9):
        for f in (mcf_single, mcf_networkx):
            assert f(p, pos0, pos1, max_iter=max_iter).tolist() == [-1, -1]
    # with C_unm = 4 the matched state is the cheaper one (6.2 < 8)
    for max_iter in (2, 3, 4, 5):
        for f in (mcf_single, mcf_networkx):
            got = f(p, pos0, pos1, max_iter=max_iter, c_unmatched=4.0)
            assert got.tolist() == [0, 0]
    # the batched entry point, padded beside a converging problem, agrees
    scores = torch.zeros(2, 3, 3)
    scores[0, :2, :1] = torch.tensor([[0.9], [0.9]])
    scores[1, :2, :2] = torch.tensor([[0.9, 0.0], [0.0, 0.9]])
    pa = torch.tensor([[[0.0, 0, 0], [3, 0, 0]], [[0, 0, 0], [1, 0, 0]]])
    pb = torch.tensor([[[0.0, 0, 0], [9, 9, 9]], [[0, 0, 0], [1, 0, 0]]])
    mask1 = torch.tensor([[True, False], [True, True]])
    for max_iter in (2, 3, 4):
        out = mcf(scores, pa, pb, mask1=mask1, max_iter=max_iter)
        assert out.tolist() == [[-1, -1], [0, 1]]


def test_candidates_tau_topk_and_unmatched_cost() -> None:
    pos = np.zeros((1, 3))
    p = np.array([[0.25, 0.5, 0.5]])
    pos1 = np.zeros((3, 3))
    assert mcf_single(p, pos, pos1).tolist() == [1]  # tie -> lower index
    assert mcf_single(p, pos, pos1, tau=0.6).tolist() == [-1]  # no candidate
    assert mcf_single(p, pos, pos1, k=0).tolist() == [-1]
    # Top-1 is column 1 (stable), the only candidate
    assert mcf_single(p, pos, pos1, k=1).tolist() == [1]
    # -log .5 = .693: unmatched is cheaper at C_unm = .5
    assert mcf_single(p, pos, pos1, c_unmatched=0.5).tolist() == [-1]
    # exact tie with the sink: the sink wins (both solvers)
    p_tie = np.array([[math.exp(-1.0), 0.0, 0.0]])
    for f in (mcf_single, mcf_networkx):
        assert f(p_tie, pos, pos1, tau=0.0, c_unmatched=1.0).tolist() == [-1]
        assert f(p_tie, pos, pos1, tau=0.0, c_unmatched=1.001).tolist() == [0]


def test_tiebreak_priority_is_fixed_and_distinct_per_row() -> None:
    r = tiebreak_priority(7, 30)
    assert r.dtype == np.int64 and r.min() >= 1
    assert (np.diff(r, axis=1) > 0).all()  # lower column -> lower priority
    assert np.array_equal(tiebreak_priority(3, 5), r[:3, :5])  # no size dependence


def _random_problem(rng: np.random.Generator, max_m: int = 8, max_n: int = 8) -> dict:
    """A small random problem with frequent ties, empty rows and empty graphs."""
    m, n = int(rng.integers(0, max_m + 1)), int(rng.integers(0, max_n + 1))
    kind = rng.integers(0, 4)
    if kind == 0:
        p = rng.random((m, n))
    elif kind == 1:  # quantised: ties in scores
        p = np.round(rng.random((m, n)) * 4) / 4
    elif kind == 2:  # a popular column (many-to-one pressure)
        p = rng.random((m, n)) ** 3
        if n:
            p[:, rng.integers(0, n)] = rng.choice([0.5, 0.9])
    else:  # mostly weak: rows without candidates
        p = rng.random((m, n)) * 0.4
    if rng.random() < 0.5:  # grid positions: ties in distances and penalties
        pos0 = rng.integers(0, 3, (m, 3)).astype(float)
        pos1 = rng.integers(0, 3, (n, 3)).astype(float)
    else:
        pos0, pos1 = rng.normal(size=(m, 3)), rng.normal(size=(n, 3))
    kw = dict(
        tau=float(rng.choice([0.0, 0.2, 0.3, 0.5])),
        k=int(rng.integers(0, 7)),
        c_unmatched=float(rng.choice([0.5, 1.0, 2.0, 5.0])),
        lam=float(rng.choice([0.0, 0.5, 1.0, 3.0])),
        max_iter=int(rng.integers(1, 6)),
        cap_max=[None, None, 0, 1, 1, 2, 3][int(rng.integers(0, 7))],
    )
    return dict(P=p, pos0=pos0, pos1=pos1, **kw)


def _objective(prob: dict, prev: np.ndarray, matches: np.ndarray) -> int:
    """Tie-broken integer objective of `matches` for the costs given by `prev`."""
    p, pos0, pos1 = prob["P"], prob["pos0"], prob["pos1"]
    m, n = p.shape
    r = tiebreak_priority(m, n)
    w = m * int(r.max()) + 1
    d0 = np.linalg.norm(pos0[:, None] - pos0[None], axis=-1)
    d1 = np.linalg.norm(pos1[:, None] - pos1[None], axis=-1)
    total = 0
    for i, j in enumerate(matches.tolist()):
        if j < 0:
            total += round(prob["c_unmatched"] * COST_SCALE) * w
            continue
        terms = [
            abs(d0[i, q] - d1[j, ell])
            for q, ell in enumerate(prev.tolist())
            if q != i and ell >= 0
        ]
        pen = max(terms, default=0.0)
        c = -math.log(min(max(p[i, j], 1e-12), 1.0)) + prob["lam"] * pen
        total += round(c * COST_SCALE) * w + int(r[i, j])
    return total


def _check_equal_or_tied(prob: dict) -> bool:
    """True when fast == reference; else assert both are optimal (a residual tie)."""
    a, b = mcf_single(**prob), mcf_networkx(**prob)
    if np.array_equal(a, b):
        return True
    prev = np.full(a.shape, -1)
    for t in range(1, prob["max_iter"] + 1):  # first iteration where they differ
        at = mcf_single(**{**prob, "max_iter": t})
        bt = mcf_networkx(**{**prob, "max_iter": t})
        if not np.array_equal(at, bt):
            cap = prob["cap_max"]
            for x in (at, bt):
                if cap is not None:
                    assert np.bincount(x[x >= 0], minlength=1).max(initial=0) <= cap
            assert _objective(prob, prev, at) == _objective(prob, prev, bt)
            return False
        prev = at
    raise AssertionError("final matches differ but no iteration does")


def _equivalence(n_problems: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    tied = sum(
        not _check_equal_or_tied(_random_problem(rng)) for _ in range(n_problems)
    )
    assert tied <= n_problems // 1000  # residual ties of the capacitated case: rare


@pytest.fixture(params=["jit", "numpy"])
def solver(request, monkeypatch) -> str:
    """Run a test with the compiled row-wise solver and with the numpy core."""
    if request.param == "jit" and not flow.flow_jit.AVAILABLE:
        pytest.skip("numba is not installed: the compiled solver is off")
    monkeypatch.setattr(flow, "USE_JIT", request.param == "jit")
    return request.param


def test_fast_equals_networkx_random_problems(solver) -> None:
    _equivalence(2_000 if solver == "jit" else 500, seed=0)  # 50,000 in test-all


def test_jit_flags_capacity_overflow_for_the_exact_solver(monkeypatch) -> None:
    if not flow.flow_jit.AVAILABLE:
        pytest.skip("numba is not installed: the compiled solver is off")
    calls = []
    numpy_core = flow._mcf_numpy
    monkeypatch.setattr(
        flow, "_mcf_numpy", lambda *a: calls.append(a[0].shape[0]) or numpy_core(*a)
    )
    p = np.array([[0.9, 0.5], [0.8, 0.6], [0.1, 0.2]])
    pos = np.zeros((3, 3))
    assert mcf_single(p, pos, pos[:2]).tolist() == [0, 0, -1]
    assert calls == []  # unlimited: row-wise, compiled only
    assert mcf_single(p, pos, pos[:2], cap_max=1).tolist() == [0, 1, -1]
    assert calls == [1]  # over-subscribed column: the exact solver took it


@pytest.mark.slow
def test_fast_equals_networkx_random_problems_many() -> None:
    _equivalence(50_000, seed=1)


def _realistic(rng: np.random.Generator, m: int, n: int) -> tuple[np.ndarray, ...]:
    """Dual-softmax-like scores with one true column per row (some shared)."""
    pos1 = rng.uniform(0, 6, (n, 3))
    gt = rng.choice(n, m, replace=True)
    pos0 = pos1[gt] + rng.normal(0, 0.05, (m, 3))
    logits = rng.normal(0, 1.5, (m, n))
    logits[np.arange(m), gt] += 5
    a = np.exp(logits - logits.max(1, keepdims=True))
    c = np.exp(logits - logits.max(0, keepdims=True))
    return (
        np.sqrt(a / a.sum(1, keepdims=True) * c / c.sum(0, keepdims=True)),
        pos0,
        pos1,
    )


@pytest.mark.parametrize(("m", "n"), [(5, 22), (17, 17)])
@pytest.mark.parametrize("cap_max", [None, 1])
def test_fast_equals_networkx_realistic_sizes(
    m: int, n: int, cap_max: int | None, solver
) -> None:
    rng = np.random.default_rng(m * 100 + n)
    for _ in range(40):
        p, pos0, pos1 = _realistic(rng, m, n)
        prob = dict(P=p, pos0=pos0, pos1=pos1, tau=0.1, cap_max=cap_max)
        assert _check_equal_or_tied(prob)


def test_capacitated_problem_beyond_exact_floats_is_refused(monkeypatch) -> None:
    """No hidden fallback to the oracle: the fast solver refuses, clearly."""
    monkeypatch.setattr(flow, "_EXACT", 0)
    p = np.full((3, 2), 0.9)
    pos = np.zeros((3, 3))
    with pytest.raises(ValueError, match="exact integer range"):
        mcf_single(p, pos, pos[:2], cap_max=1)


def test_reference_and_fast_solver_do_not_import_each_other() -> None:
    import ast
    from pathlib import Path

    for mod, other in (("flow", "flow_reference"), ("flow_reference", "flow")):
        src = Path(flow.__file__).with_name(f"{mod}.py").read_text()
        names = {
            n.module if isinstance(n, ast.ImportFrom) else a.name
            for n in ast.walk(ast.parse(src))
            if isinstance(n, ast.Import | ast.ImportFrom)
            for a in (n.names if isinstance(n, ast.Import) else [n])
        }
        assert f"sga.allocators.{other}" not in names, mod


def test_gathered_penalty_equals_networkx(monkeypatch) -> None:
    monkeypatch.setattr(flow, "USE_JIT", False)  # a path of the numpy core
    monkeypatch.setattr(flow, "_TABLE_MAX", 0)  # large-problem penalty path
    rng = np.random.default_rng(5)
    for _ in range(500):
        assert _check_equal_or_tied(_random_problem(rng))


def test_batched_equals_single_with_padding_and_dustbin(solver) -> None:
    rng = np.random.default_rng(4)
    for cap in (None, 1):
        probs = [_random_problem(rng, 6, 7) for _ in range(16)]
        b, mm, nn = 16, 6, 7
        scores = torch.rand(b, mm + 1, nn + 1, dtype=torch.float64)  # junk padding
        pos0 = torch.full((b, mm, 3), float("nan"))  # padding may hold anything
        pos1 = torch.full((b, nn, 3), float("nan"))
        mask0 = torch.zeros(b, mm, dtype=torch.bool)
        mask1 = torch.zeros(b, nn, dtype=torch.bool)
        for s, pr in enumerate(probs):
            m, n = pr["P"].shape
            scores[s, :m, :n] = torch.from_numpy(pr["P"])
            pos0[s, :m], pos1[s, :n] = (
                torch.from_numpy(pr["pos0"]),
                torch.from_numpy(pr["pos1"]),
            )
            mask0[s, :m], mask1[s, :n] = True, True
        kw = dict(tau=0.2, k=3, c_unmatched=2.0, lam=1.0, max_iter=5, cap_max=cap)
        out = mcf(scores, pos0, pos1, mask0=mask0, mask1=mask1, **kw)
        assert out.dtype == torch.long and out.shape == (b, mm)
        for s, pr in enumerate(probs):
            m, n = pr["P"].shape
            ref = mcf_networkx(pr["P"], pos0[s, :m].numpy(), pos1[s, :n].numpy(), **kw)
            assert out[s, :m].tolist() == ref.tolist()
            assert (out[s, m:] == -1).all()
        # the chunked path and the gathered (untabulated) penalty agree
        for name in ("_CHUNK", "_TABLE_MAX"):
            saved = getattr(flow, name)
            try:
                setattr(flow, name, 1)
                out2 = mcf(scores, pos0, pos1, mask0=mask0, mask1=mask1, **kw)
            finally:
                setattr(flow, name, saved)
            assert torch.equal(out, out2)


def test_without_dustbin_and_empty_inputs() -> None:
    s = torch.tensor([[[0.9, 0.1], [0.2, 0.8]]])
    pos = torch.zeros(1, 2, 3)
    assert mcf(s, pos, pos, dustbin=False).tolist() == [[0, 1]]
    g = s.clone().requires_grad_(True)  # no grad needed, float32 accepted
    assert mcf(g, pos, pos, dustbin=False).tolist() == [[0, 1]]
    assert mcf(
        torch.rand(2, 1, 4), torch.zeros(2, 0, 3), torch.zeros(2, 3, 3)
    ).shape == (2, 0)
    assert (
        mcf(torch.rand(2, 3, 1), torch.zeros(2, 2, 3), torch.zeros(2, 0, 3)).tolist()
        == [[-1, -1]] * 2
    )
    assert mcf_single(np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((4, 3))).shape == (
        0,
    )
    assert (
        mcf_networkx(np.zeros((3, 0)), np.zeros((3, 3)), np.zeros((0, 3))).tolist()
        == [-1] * 3
    )


def test_invalid_parameters_raise() -> None:
    p, pos = np.full((2, 2), 0.5), np.zeros((2, 3))
    bad_params = (
        dict(max_iter=0),
        dict(k=-1),
        dict(cap_max=-1),
        dict(tau=float("nan")),
        dict(lam=-1.0),  # a negative penalty weight would reward inconsistency
    )
    for bad in bad_params:
        with pytest.raises(ValueError):
            mcf_single(p, pos, pos, **bad)
        with pytest.raises(ValueError):
            mcf_networkx(p, pos, pos, **bad)
    with pytest.raises(ValueError, match="finite"):
        mcf_single(np.array([[np.nan, 0.5]]), np.zeros((1, 3)), pos)
    with pytest.raises(ValueError, match="fit"):
        mcf(torch.rand(1, 3, 3), torch.zeros(1, 3, 3), torch.zeros(1, 2, 3))


def test_priorities_computed_in_place_equal_the_table():
    from sga.allocators import flow_jit
    from sga.allocators.problem import TIE_SPAN, tiebreak_of

    for m, n in ((1, 1), (7, 300), (300, 5)):
        grid = flow._tiebreak_cached(m, n)
        i, j = np.meshgrid(np.arange(m), np.arange(n), indexing="ij")
        assert np.array_equal(tiebreak_of(i, j), grid)
        assert flow._tiebreak_span(m, n) == grid.max() + 1
        pick = [(0, 0), (m - 1, n - 1), (m // 2, n // 3)]
        for a, b in pick:
            assert flow_jit.priority(a, b, TIE_SPAN) == grid[a, b]


def test_compiled_solver_without_tables_and_float32_scores_is_identical(monkeypatch):
    """Large problems skip the distance tables and the float64 copy: same matches."""
    g = torch.Generator().manual_seed(5)
    for _ in range(30):
        b, m, n = 2, *(int(x) for x in torch.randint(2, 30, (2,), generator=g))
        scores = torch.rand(b, m + 1, n + 1, generator=g) ** 3
        pos0 = torch.rand(b, m, 3, generator=g) * 4
        pos1 = torch.rand(b, n, 3, generator=g) * 4
        want = flow.mcf(scores.double(), pos0, pos1)
        monkeypatch.setattr(flow, "_DIST_TABLE_MAX", 0)
        got = flow.mcf(scores.float(), pos0, pos1)
        monkeypatch.undo()
        assert torch.equal(got, want)
