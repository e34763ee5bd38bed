"""`python -m sga.experiments run TABLE... | all`: the paper's tables as jobs.

    python -m sga.experiments run 3 4 5 --scale demo --launcher local
    python -m sga.experiments run all --scale paper --launcher slurm --dry-run
    python -m sga.experiments list

Each table's fits and evaluations run on submitit (``--launcher local``: this
machine, ``--workers`` jobs at a time; ``slurm``: sbatch with each job's CPUs,
GPUs, memory and time; ``debug``: in this process), cached under
``<out>/<scale>/jobs`` by the hash of their command and configs, so a rerun only
does what is missing. A failed job is retried once, then reported with its log;
the tables that need it are not written. The tables go to
``<out>/<scale>/table_NN.md`` and ``.json`` with the paper's numbers beside ours
(:mod:`sga.pipelines.plans`). ``--dry-run`` prints the plan: every job,
what it needs, whether it is cached, its estimated hours and, for Slurm, its
sbatch request. Tables without a plan yet are listed with the command that
produces their numbers today.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

PROG = "python -m sga.experiments"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run (or plan) the jobs of tables")
    run.add_argument("tables", nargs="+", help="table numbers (3 4 5 10) or all")
    run.add_argument("--scale", default="demo", choices=["demo", "paper"])
    run.add_argument("--launcher", default="local", choices=["local", "slurm", "debug"])
    run.add_argument("--workers", type=int, default=1, help="local jobs at a time")
    run.add_argument("--seeds", type=int, help="seeds per model (scale's default)")
    run.add_argument("--out", default="results", help="results folder")
    run.add_argument("--configs", default="configs", help="where config names resolve")
    run.add_argument(
        "--scans",
        help="ScanNet scans (array layout) for the registration tables "
        "(default: the scale's, the shared fixtures beside a checkout)",
    )
    run.add_argument("--dry-run", action="store_true", help="print the plan only")
    sub.add_parser("list", help="the tables and how each is produced")
    return p


def _list() -> int:
    from sga.pipelines.plans.registry import NOT_PLANNED, PLANS

    for name, t in PLANS.items():
        print(f"{', '.join(t.numbers):<12} planned ({name})")
    for n, how in NOT_PLANNED.items():
        print(f"{n:<12} not planned yet: {how}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    args = _parser().parse_args(argv)
    if args.command == "list":
        return _list()

    from sga.data.errors import DataError
    from sga.data.io import write_json
    from sga.pipelines.jobs import launch, sbatch_script
    from sga.pipelines.plans import registry as ex
    from sga.pipelines.plans.common import SCALES

    try:
        plans, missing = ex.select(args.tables)
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    scale = SCALES[args.scale]
    scale = replace(scale, configs=args.configs, scans=args.scans or scale.scans)
    seeds = args.seeds or scale.seeds
    jobs, needs = {}, {}  # needs: plan -> the names of its jobs
    for name in plans:
        plan_jobs = ex.PLANS[name].jobs(scale, seeds)
        for j in plan_jobs:  # two tables share a job once: the same job, one name
            if jobs.setdefault(j.name, j) != j:
                raise ValueError(f"plan {name}: two different jobs named {j.name!r}")
        needs[name] = {j.name for j in plan_jobs}
    root = Path(args.out) / args.scale
    t0 = time.perf_counter()
    outcomes = launch(
        list(jobs.values()),
        root,
        args.launcher,
        args.workers,
        args.configs,
        dry_run=args.dry_run,
    )
    by_name = {o.name: o for o in outcomes}
    failed = [o for o in outcomes if o.status in ("failed", "blocked")]
    unwritten: list[str] = []  # plans whose results could not be rendered
    if args.dry_run:
        print(
            f"plan: {len(jobs)} jobs for {', '.join(plans) or 'nothing'} ({args.scale})"
        )
        for o in outcomes:
            j = jobs[o.name]
            need = f" after {', '.join(j.needs)}" if j.needs else ""
            hours = "?" if j.hours is None else f"{j.hours:.2f} h"
            basis = j.basis or "no estimate"
            print(f"  {o.status:<8} {o.name:<28} {hours:>9}{need}  [{basis}]")
            if args.launcher == "slurm":
                flags = sbatch_script(j, Path(o.folder)).splitlines()
                sb = [
                    ln[len("#SBATCH ") :] for ln in flags if ln.startswith("#SBATCH --")
                ]
                keep = ("--cpus", "--gpus", "--mem", "--time", "--job-name")
                print(
                    "           sbatch " + " ".join(s for s in sb if s.startswith(keep))
                )
        h = ex.plan_hours([jobs[o.name] for o in outcomes if o.status == "planned"])
        print(
            f"estimate: {h['hours']:.1f} h one job after another: runs recorded in"
            " results/<scale>/ where the tables ran the job, else the CPU rates"
            " bench_training measured"
            " (2 threads) with the demo fits' share of validation and start-up;"
            f" {h['jobs_without_estimate']} jobs without an estimate (evaluations"
            " without a recorded run); GPU hours: not measured (no GPU was lent)"
        )
    else:
        meta = {
            "scale": args.scale,
            "seeds": seeds,
            "launcher": args.launcher,
            "command": " ".join([PROG, *(sys.argv[1:] if argv is None else argv)]),
            "wall_s": round(time.perf_counter() - t0, 1),  # this run (cached: short)
            "jobs_wall_s": round(sum(o.wall_s or 0 for o in outcomes), 1),  # all runs
            "jobs": {
                o.name: {"status": o.status, "wall_s": o.wall_s, "folder": o.folder}
                for o in outcomes
            },
        }
        for name in plans:
            plan = ex.PLANS[name]
            bad = [o.name for o in failed if o.name in needs[name]]
            if bad:
                print(
                    f"tables {', '.join(plan.numbers)}: not written, jobs failed: {bad}"
                )
                continue
            try:  # a results file that is not one: this plan's tables only
                tables = plan.render(by_name, scale, seeds)
            except DataError as e:
                unwritten.append(name)
                print(
                    f"tables {', '.join(plan.numbers)}: not written: {e}",
                    file=sys.stderr,
                )
                continue
            for path in ex.write_tables(root, tables, meta):
                print(f"wrote {path}")
        for o in failed:
            print(f"{o.status}: {o.name}: {o.error}", file=sys.stderr)
        write_json(root / "outcomes.json", {**meta, "unwritten": unwritten})
    for n in missing:
        print(f"table {n}: not planned yet ({ex.NOT_PLANNED[n]})")
    return 1 if failed or unwritten else 0


if __name__ == "__main__":
    sys.exit(main())
