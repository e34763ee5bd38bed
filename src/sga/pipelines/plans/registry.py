"""The paper's tables as experiment plans, and where each is written.

A table (:data:`TABLES`) names the plan whose jobs produce it at a scale
(:data:`~sga.pipelines.plans.common.SCALES`) and renders their results beside the
paper's numbers (:mod:`sga.report.paper_numbers`) into
``<out>/<scale>/table_NN.md`` and ``.json``. Jobs run through
:func:`sga.pipelines.jobs.launch`, so a fit shared by two tables runs once and a
rerun does only what is missing. Tables without a plan yet are listed with the
command that produces their numbers today (:data:`NOT_PLANNED`); they are
reported as such by every run, never skipped silently.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sga.data.durable import atomic_write
from sga.data.io import write_json
from sga.data.safe_files import read_bytes
from sga.pipelines.jobs import Job, Outcome
from sga.pipelines.plans import (
    matching,
    place_retrieval,
    point_registration,
    setup_tables,
    subscan_matching,
    training_regimes,
)
from sga.pipelines.plans.common import Scale

FIGURE_MAX_BYTES = 32 << 20  # a PNG an evaluation drew

NOT_PLANNED: dict[str, str] = {}  # table -> the command that makes it today


@dataclass(frozen=True)
class Table:
    """A plan: its jobs at a scale, and how its results become tables."""

    numbers: tuple[str, ...]
    jobs: Callable[[Scale, int], list[Job]]
    render: Callable[[dict[str, Outcome], Scale, int], dict[str, tuple[str, dict]]]


PLANS = {
    "stats": Table(("01",), setup_tables.stats_jobs, setup_tables.render_stats),
    "variants": Table(("02",), setup_tables.variant_jobs, setup_tables.render_variants),
    "matching": Table(
        ("03", "04", "05"), matching.matching_jobs, matching.render_matching
    ),
    "many_to_one": Table(
        ("many_to_one",), matching.matching_jobs, matching.render_many_to_one
    ),
    "retrieval": Table(
        ("06", "07"), place_retrieval.retrieval_jobs, place_retrieval.render_retrieval
    ),
    "s2s": Table(
        ("08", "radar_s2s", "overlap"),
        subscan_matching.s2s_jobs,
        subscan_matching.render_s2s,
    ),
    "finetune": Table(
        ("11",), training_regimes.finetune_jobs, training_regimes.render_finetune
    ),
    "joint": Table(("12",), training_regimes.joint_jobs, training_regimes.render_joint),
    "registration": Table(
        ("09", "13"),
        point_registration.registration_jobs,
        point_registration.render_registration,
    ),
    "s2s_registration": Table(
        ("14",),
        point_registration.s2s_registration_jobs,
        point_registration.render_s2s_registration,
    ),
    "features": Table(("10",), matching.feature_jobs, matching.render_features),
    "radar": Table(("radar",), matching.radar_jobs, matching.render_radar),
}
TABLES = {n: name for name, t in PLANS.items() for n in t.numbers}  # number -> plan


def select(names: Sequence[str]) -> tuple[list[str], list[str]]:
    """The plans that `names` (table numbers, ``all``) need, and the tables asked
    for that have no plan yet.

    Raises:
        ValueError: a name that is no table of the paper.
    """
    known = set(TABLES) | set(NOT_PLANNED)
    want: list[str] = []
    for n in names:
        n = n.zfill(2) if n.isdigit() else n
        if n == "all":
            want += sorted(known)
        elif n not in known:
            raise ValueError(
                f"no table {n!r}; choose from all, {', '.join(sorted(known))}"
            )
        else:
            want.append(n)
    plans = sorted({TABLES[n] for n in want if n in TABLES})
    return plans, sorted({n for n in want if n in NOT_PLANNED})


def write_tables(
    out: Path, tables: dict[str, tuple[str, dict]], meta: dict[str, Any]
) -> list[Path]:
    """`table_NN.md` and `.json` per table (`figure_NAME` for a figure), and the
    figures a table names in its ``files`` (name -> a job's file, or the bytes
    drawn), crash-safe; the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for number, (md, doc) in tables.items():
        files = doc.get("files", {})  # figures: a job's file (its path), or bytes
        for name, src in files.items():
            with atomic_write(out / name) as f:
                f.write(
                    src
                    if isinstance(src, bytes)
                    else read_bytes(src, FIGURE_MAX_BYTES, what="figure")
                )
            written.append(out / name)
        if files:
            doc = {**doc, "files": sorted(files)}
        stem = out / f"{'table' if number.isdigit() else 'figure'}_{number}"
        with atomic_write(stem.with_suffix(".md"), "w") as f:
            f.write(md)
        write_json(stem.with_suffix(".json"), {**doc, **meta})  # strict: no NaN
        written += [stem.with_suffix(".md"), stem.with_suffix(".json")]
    return written


def plan_hours(jobs: Sequence[Job]) -> dict[str, float]:
    """The estimated hours of `jobs` one after another, at the CPU rates their
    estimates name (those with one), and how many jobs have none."""
    hours = sum(j.hours for j in jobs if j.hours is not None)
    return {"hours": hours, "jobs_without_estimate": sum(j.hours is None for j in jobs)}
