"""Shared steps of the benches that train demo variants: train (or reuse) one
variant per seed, evaluate its checkpoint (reused when present), F1 per group,
95 % t-intervals over seeds; :func:`run_jobs` runs the fits and evaluations in
several one-thread processes."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sga.fit import main as fit
from sga.metrics.intervals import format_interval
from sga.pipelines.matching_eval import run_evaluation


def checkpoint(
    runs: Path,
    variant: str,
    seed: int,
    overrides: Sequence[str] = (),
    config: str = "demo.yaml",
) -> Path:
    """Train `config` with `overrides` (or reuse a finished run); its best
    checkpoint. The run lives in `runs/<variant>_s<seed>`."""
    root = runs / f"{variant}_s{seed}"
    done = root / "done.json"
    if done.exists():
        return Path(json.loads(done.read_text())["ckpt"])
    cli = fit(
        [
            "fit",
            "--config",
            config,
            f"--seed_everything={seed}",
            "--trainer.logger=false",
            "--trainer.enable_progress_bar=false",
            f"--trainer.default_root_dir={root}",
            *overrides,
        ]
    )
    cb = cli.trainer.checkpoint_callback
    ckpt = cb.best_model_path or cb.last_model_path
    done.write_text(json.dumps({"ckpt": ckpt, "overrides": list(overrides)}))
    return Path(ckpt)


def evaluate(
    runs: Path,
    ckpt: Path,
    tag: str,
    command: str,
    without: tuple[str, ...] = (),
    protocol: str = "paper",
) -> dict:
    """`{group: {method: metrics}}` of one checkpoint under `protocol` (default
    `paper`), with every baseline, MNN and MCF, as `make demo` evaluates (reused
    when `runs/eval/<tag>/results.json` exists)."""
    out = runs / "eval" / tag
    if (out / "results.json").exists():
        return json.loads((out / "results.json").read_text())["results"]
    summary, _ = run_evaluation(
        [str(ckpt)],
        out=out,
        without=without,
        protocol=protocol,
        command=f"{command} ({tag})",
    )
    return summary


def model_f1(results: dict, group: str, allocator: str = "MCF") -> float:
    """F1 of the one checkpoint's row with `allocator` in a group."""
    (name,) = [k for k in results[group] if k.endswith(f"+ {allocator}")]
    return results[group][name]["f1"]


def t_interval(x: Sequence[float]) -> str:
    """`mean [lo, hi]` 95 % t-interval over seeds (the mean alone for one)."""
    return format_interval(x)


def compare(
    f1: dict[tuple[str, str], list[float]], a: str, b: str, label: str
) -> list[dict]:
    """Rows `method, <group>..., mean` for variants `a` and `b` of
    `f1[(variant, group)]` (one value per seed), then the row `label` = a - b."""
    groups = sorted({g for _, g in f1})
    rows = []
    for v in (a, b):
        row = {"method": v, **{g: t_interval(f1[v, g]) for g in groups}}
        row["mean"] = t_interval(np.mean([f1[v, g] for g in groups], axis=0))
        rows.append(row)
    diff = {g: np.subtract(f1[a, g], f1[b, g]) for g in groups}
    rows.append(
        {
            "method": label,
            **{g: t_interval(diff[g]) for g in groups},
            "mean": t_interval(np.mean([diff[g] for g in groups], axis=0)),
        }
    )
    return rows


@dataclass(frozen=True)
class Job:
    """One fit of a variant (`tag` None) or one evaluation of its checkpoint."""

    variant: str
    seed: int
    overrides: tuple[str, ...] = ()
    config: str = "demo.yaml"
    tag: str | None = None  # evaluation tag (`runs/eval/<tag>`)
    without: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return f"eval_{self.tag}" if self.tag else f"fit_{self.variant}_s{self.seed}"

    @property
    def fit(self) -> str:
        return f"fit_{self.variant}_s{self.seed}"


def do(runs: Path, job: Job, command: str) -> None:
    """Run (or reuse) one job."""
    ckpt = checkpoint(runs, job.variant, job.seed, job.overrides, job.config)
    if job.tag:
        evaluate(runs, ckpt, job.tag, command, job.without)


def _worker(runs: Path, jobs: Sequence[Job], command: str) -> None:
    """Claim and run jobs until none is left: a fit at once, an evaluation once
    its fit is done. Claims are files of `runs/claims` (created exclusively)
    holding `running`, `done` or `failed`."""
    import torch

    torch.set_num_threads(1)
    claims = runs / "claims"
    parent = os.getppid()
    while os.getppid() == parent:  # a killed bench takes no new job
        state = {j.name: _state(claims / j.name) for j in jobs}
        todo = [j for j in jobs if state[j.name] is None]
        if not todo:
            return
        if any(state.get(j.fit) == "failed" for j in todo):
            raise RuntimeError(f"a fit failed; see the other worker ({claims})")
        ready = [j for j in todo if not j.tag or state.get(j.fit, "done") == "done"]
        if not ready:
            time.sleep(10)
            continue
        job = ready[0]
        try:
            os.close(os.open(claims / job.name, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            continue  # the other worker took it
        (claims / job.name).write_text("running")
        try:
            do(runs, job, command)
        except BaseException:
            (claims / job.name).write_text("failed")
            raise
        (claims / job.name).write_text("done")


def _state(path: Path) -> str | None:
    try:
        return path.read_text() or "running"
    except FileNotFoundError:
        return None


def run_jobs(runs: Path, jobs: Sequence[Job], command: str, workers: int = 1) -> None:
    """Run `jobs` (fits and evaluations; finished ones are reused) in this
    process, or in `workers` processes of one thread each. On this 2-core Xeon
    two one-thread processes fit two demo models in 27 min, where one
    two-thread process fits one in about 16 min: 1.2x the throughput."""
    if workers <= 1:
        for job in jobs:
            do(runs, job, command)
        return
    claims = runs / "claims"
    shutil.rmtree(claims, ignore_errors=True)  # a crashed run's claims
    claims.mkdir(parents=True)
    ctx = mp.get_context("spawn")
    procs = [
        ctx.Process(target=_worker, args=(runs, list(jobs), command))
        for _ in range(workers)
    ]
    for p in procs:
        p.start()
    for p in procs:
        p.join()
    shutil.rmtree(claims, ignore_errors=True)
    bad = [p.exitcode for p in procs if p.exitcode]
    if bad:
        raise RuntimeError(f"{len(bad)} of {workers} workers failed (exit {bad})")
