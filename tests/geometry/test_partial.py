"""Partial rescans made from a real second scan of the room (scene0000_01)."""

from __future__ import annotations

import numpy as np
import pytest

from sga.geometry.partial import rescan_pair, second_scan
from sga.metrics.registration import rre_deg, rte_m
from sga.pipelines.align_graphs import align
from sga.pipelines.align_report import metrics


@pytest.mark.slow  # one FPFH registration of the two full scans (~25 s)
def test_views_of_the_second_scan_align_onto_views_of_the_first(
    shared_scan, shared_scan_01
):
    (scan, names), (other, other_names) = shared_scan, shared_scan_01
    s = second_scan(
        scan.xyz, scan.instance_ids, names,
        other.xyz, other.instance_ids, other_names,
    )  # fmt: skip
    assert s.fitness > 0.5 and s.associated >= 40
    first = set(np.unique(scan.instance_ids)) - {0}
    shared = (set(np.unique(s.instance_ids)) - {0}) & first
    assert len(shared) == s.associated  # associated instances took scan 0's ids
    # an associated instance sits where scan 0 has it (registered, same label)
    for i in sorted(shared)[:10]:
        c0 = scan.xyz[scan.instance_ids == i].mean(0)
        c1 = s.xyz[s.instance_ids == i].mean(0)
        assert np.linalg.norm(c0 - c1) < 0.5 and s.names[i] == names[i]
    for trial in range(3):
        pair = rescan_pair(scan.xyz, scan.instance_ids, names, 0, trial, second=s)
        gt = pair.matches0
        ok = np.flatnonzero(gt >= 0)
        assert len(ok) >= 10
        assert all(pair.graph0.names[i] == pair.graph1.names[gt[i]] for i in ok)
        r = align(pair.graph0, pair.graph1)
        raw = metrics(r.model_matches0, gt)["f1"]
        verified = metrics(r.matches0, gt)["f1"]
        assert verified >= raw and verified >= 0.8
        T = r.transformation
        assert rre_deg(T, pair.T_true) < 3.0 and rte_m(T, pair.T_true) < 0.2
