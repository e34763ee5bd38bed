"""Experiment jobs on submitit: cached by their command's hash, run locally or on Slurm.

A :class:`Job` is one command line of an sga command (``python -m sga.fit fit
...``, ``python -m sga.evaluate ...``) that writes into its own folder. Its
folder's name carries a hash of the command, of the config files it names and of
the jobs it reads from, so a rerun does only what is missing or changed. A job
that finished holds ``done.json`` (written last, crash-safely); anything else in
a job folder is a killed attempt's leftover and is cleared before the next one.

:func:`launch` runs jobs in dependency order on a submitit executor: ``local``
(one process per job on this machine, at most `workers` at a time), ``slurm``
(``sbatch``, with the CPUs, GPUs, memory and time of each job's
:class:`Resources`) or ``debug`` (in this process, submitit's debugger on a
failure). A failed job is retried once
(:data:`RETRIES`); a job that still fails is reported, and the jobs that need it
are reported as blocked: nothing is skipped silently.

In a command line, ``@out`` stands for the job's folder and ``@job:NAME`` for
the result of job NAME (a fit's best checkpoint, another job's folder).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from sga.data.durable import atomic_write, writer_lock
from sga.data.errors import DataError
from sga.data.io.json_files import read_json

OUT = "@out"  # the job's own folder, in a command line
REF = "@job:"  # @job:NAME, the result of job NAME
DONE = "done.json"
RETRIES = 1  # a failed job runs once more before it is reported as failed
LAUNCHERS = ("local", "slurm", "debug")
POLL_S = 0.5  # how often the local launcher looks at running jobs


@dataclass(frozen=True)
class Resources:
    """What one job asks of a machine (Slurm's request; the local launcher sets
    the job's thread count from `cpus`)."""

    cpus: int = 2
    gpus: int = 0
    mem_gb: int = 8
    timeout_min: int = 120


@dataclass(frozen=True)
class Job:
    """One sga command run into its own folder.

    Args:
        name: unique in a plan; the folder's readable part.
        module: the command's module (``sga.fit``).
        argv: its arguments; ``@out`` and ``@job:NAME`` are filled in at run time.
        kind: ``"fit"``: the result is the fit's best checkpoint (else its last);
            otherwise the job's folder.
        resources: what it asks of a machine.
        hours: estimated hours on `resources` (None: no measurement to go by).
        basis: how `hours` was estimated (measured or extrapolated, from what).
    """

    name: str
    module: str
    argv: tuple[str, ...]
    kind: Literal["fit", "run"] = "run"
    resources: Resources = field(default_factory=Resources)
    hours: float | None = None
    basis: str = ""

    @property
    def needs(self) -> tuple[str, ...]:
        """The jobs whose results this one reads (``@job:NAME`` in its argv)."""
        return tuple(a[len(REF) :] for a in self.argv if a.startswith(REF))


def _config_files(argv: Sequence[str], configs: Path) -> list[Path]:
    """The config files a command line names (``--config X``; bare names are
    looked up in `configs`, like sga.config does)."""
    out = []
    for flag, value in zip(argv, argv[1:]):
        if flag == "--config":
            p = Path(value)
            out.append(p if p.exists() else configs / value)
    return out


def job_keys(jobs: Sequence[Job], configs: Path) -> dict[str, str]:
    """Each job's cache key: its command, the bytes of the config files it
    names, and its dependencies' keys (a changed fit re-runs its evaluations).

    Raises:
        ValueError: a repeated name, a reference to no job, or a cycle.
    """
    by_name = {j.name: j for j in jobs}
    if len(by_name) != len(jobs):
        raise ValueError("job names must be unique")
    keys: dict[str, str] = {}

    def key(name: str, seen: tuple[str, ...]) -> str:
        if name in keys:
            return keys[name]
        if name in seen:
            raise ValueError(f"jobs form a cycle: {' -> '.join((*seen, name))}")
        if name not in by_name:
            raise ValueError(
                f"job {seen[-1]!r} reads job {name!r}, which the plan lacks"
            )
        j = by_name[name]
        h = hashlib.sha256(j.module.encode())
        for a in j.argv:
            if a.startswith(REF):
                a = REF + key(a[len(REF) :], (*seen, name))
            h.update(b"\0" + a.encode())
        for f in _config_files(j.argv, configs):
            h.update(b"\0" + (f.read_bytes() if f.is_file() else b"missing"))
        keys[name] = f"{name}-{h.hexdigest()[:12]}"
        return keys[name]

    for j in jobs:
        key(j.name, ())
    return keys


def read_done(folder: Path) -> dict | None:
    """A finished job's record (None: not finished, or a record that is not one
    this module wrote: the job runs again)."""
    if not (folder / DONE).is_file():
        return None
    try:
        done = read_json(folder / DONE, max_bytes=1 << 20)
    except DataError:
        return None
    ok = isinstance(done, dict) and isinstance(done.get("result"), str)
    return done if ok and isinstance(done.get("wall_s"), int | float) else None


def fit_checkpoint(folder: Path) -> Path:
    """The best checkpoint a fit left in `folder` (its last when none is best).

    Raises:
        FileNotFoundError: the fit wrote no checkpoint.
    """
    ckpts = sorted(folder.rglob("*.ckpt"))
    best = [c for c in ckpts if c.name.startswith("best")]
    last = [c for c in ckpts if c.name.startswith("last")]
    for found in (best, last, ckpts):
        if found:
            return max(found, key=lambda c: c.stat().st_mtime)
    raise FileNotFoundError(f"{folder}: the fit wrote no checkpoint")


def _die_with_parent() -> None:
    """In the command's process (Linux): be killed when the worker that started
    it dies, so that a retry never runs beside an orphan of a killed attempt."""
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL))


def run_job(folder: str, module: str, argv: list[str], kind: str, cpus: int) -> str:
    """Run one job's command into `folder` (the function a submitit worker runs);
    the job's result.

    A finished folder is left as it is; a killed attempt's leftovers are cleared
    first. The command's output goes to ``log.txt``; ``done.json`` is written
    last.

    Raises:
        RuntimeError: the command failed (naming its log).
    """
    out = Path(folder)
    with writer_lock(out):
        done = read_done(out)
        if done is not None:  # another launcher finished it meanwhile
            return done["result"]
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        env = {**os.environ, "OMP_NUM_THREADS": str(cpus), "MKL_NUM_THREADS": str(cpus)}
        env["PYTHONUNBUFFERED"] = "1"
        t0 = time.perf_counter()
        with open(out / "log.txt", "wb") as log:
            rc = subprocess.call(
                [sys.executable, "-m", module, *argv],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                preexec_fn=_die_with_parent if sys.platform == "linux" else None,
            )
        if rc:
            tail = (out / "log.txt").read_bytes()[-2000:].decode(errors="replace")
            raise RuntimeError(
                f"python -m {module} exited {rc} (log {out / 'log.txt'}):\n{tail}"
            )
        result = str(fit_checkpoint(out) if kind == "fit" else out)
        record = {
            "module": module,
            "argv": argv,
            "result": result,
            "wall_s": round(time.perf_counter() - t0, 1),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        with atomic_write(out / DONE, "w") as f:
            json.dump(record, f, indent=1)
        return result


@dataclass
class Outcome:
    """What became of one job in a launch."""

    name: str
    folder: str
    status: Literal["cached", "done", "failed", "blocked", "planned"]
    attempts: int = 0
    wall_s: float | None = None
    error: str = ""
    result: str | None = None


def plan_order(jobs: Sequence[Job]) -> list[list[Job]]:
    """The jobs in waves: each wave needs only jobs of earlier waves."""
    level: dict[str, int] = {}
    by_name = {j.name: j for j in jobs}

    def depth(j: Job) -> int:
        if j.name not in level:
            level[j.name] = 1 + max((depth(by_name[n]) for n in j.needs), default=-1)
        return level[j.name]

    waves: list[list[Job]] = []
    for j in jobs:
        d = depth(j)
        while len(waves) <= d:
            waves.append([])
        waves[d].append(j)
    return waves


def executor(launcher: str, folder: Path, resources: Resources, name: str) -> Any:
    """A submitit executor for one job's `resources`."""
    import submitit

    if launcher == "debug":
        return submitit.DebugExecutor(folder)
    if launcher == "local":
        ex = submitit.LocalExecutor(folder)
        ex.update_parameters(timeout_min=resources.timeout_min)  # submitit's is 5
        return ex
    if launcher != "slurm":
        raise ValueError(f"launcher must be one of {LAUNCHERS}, got {launcher!r}")
    ex = submitit.SlurmExecutor(folder)
    ex.update_parameters(**slurm_parameters(resources, name))
    return ex


def slurm_parameters(resources: Resources, name: str) -> dict[str, Any]:
    """submitit's SlurmExecutor parameters (sbatch's --cpus-per-task, --gpus-per-node,
    --mem, --time, --job-name) of one job."""
    params: dict[str, Any] = {
        "job_name": f"sga-{name}",
        "cpus_per_task": resources.cpus,
        "mem": f"{resources.mem_gb}GB",
        "time": resources.timeout_min,
        "nodes": 1,
        "ntasks_per_node": 1,
    }
    if resources.gpus:
        params["gpus_per_node"] = resources.gpus
    return params


def sbatch_script(job: Job, folder: Path) -> str:
    """The sbatch script that ``--launcher slurm`` submits for `job` (for a dry run)."""
    # submitit's own renderer (what SlurmExecutor writes); the command is the
    # worker submitit starts with the pickled job
    from submitit.slurm.slurm import _make_sbatch_string

    command = f"{sys.executable} -u -m submitit.core._submit {folder / 'submitit'}"
    return _make_sbatch_string(
        command=command,
        folder=folder / "submitit",
        **slurm_parameters(job.resources, job.name),
    )


def launch(
    jobs: Sequence[Job],
    root: str | os.PathLike,
    launcher: str = "local",
    workers: int = 1,
    configs: str | os.PathLike = "configs",
    dry_run: bool = False,
    retries: int = RETRIES,
    log: Callable[[str], None] = print,
) -> list[Outcome]:
    """Run `jobs` (finished ones are reused) in dependency order; what became of each.

    Args:
        jobs: the plan.
        root: the cache; job folders are ``root/jobs/<name>-<hash>``.
        launcher: one of :data:`LAUNCHERS`.
        workers: jobs at a time with the local launcher (Slurm queues them all).
        configs: where bare config names are found.
        dry_run: say what would run, run nothing.
        retries: runs after the first that a failed job gets.
        log: where progress lines go.
    """
    if launcher not in LAUNCHERS:
        raise ValueError(f"launcher must be one of {LAUNCHERS}, got {launcher!r}")
    root = Path(root)
    keys = job_keys(jobs, Path(configs))
    folders = {j.name: root / "jobs" / keys[j.name] for j in jobs}
    outcomes: dict[str, Outcome] = {}
    for wave in plan_order(jobs):
        todo: list[Job] = []
        for j in wave:
            o = outcomes[j.name] = Outcome(j.name, str(folders[j.name]), "planned")
            done = read_done(folders[j.name])
            if done is not None:
                o.status, o.result, o.wall_s = "cached", done["result"], done["wall_s"]
            elif bad := [
                n for n in j.needs if outcomes[n].status in ("failed", "blocked")
            ]:
                o.status, o.error = "blocked", f"needs {', '.join(bad)}"
                log(f"blocked  {j.name}: {o.error}")
            else:
                todo.append(j)
        if dry_run:
            continue
        _run_wave(todo, folders, outcomes, launcher, root, workers, retries, log)
    return [outcomes[j.name] for j in jobs]


def _argv(job: Job, folder: Path, outcomes: dict[str, Outcome]) -> list[str]:
    out = []
    for a in job.argv:
        if a == OUT:
            a = str(folder)
        elif a.startswith(REF):
            a = str(outcomes[a[len(REF) :]].result)
        out.append(a)
    return out


def _run_wave(
    todo: list[Job],
    folders: dict[str, Path],
    outcomes: dict[str, Outcome],
    launcher: str,
    root: Path,
    workers: int,
    retries: int,
    log: Callable[[str], None],
) -> None:
    """Submit the jobs of one wave (at most `workers` at a time locally), retry
    the failures, record each outcome."""
    queue = [(j, 0) for j in todo]
    running: list[tuple[Job, int, Any, float]] = []
    limit = max(1, workers) if launcher == "local" else len(queue) or 1
    while queue or running:
        while queue and len(running) < limit:
            j, attempt = queue.pop(0)
            ex = executor(launcher, root / "submitit", j.resources, j.name)
            args = [str(folders[j.name]), j.module, _argv(j, folders[j.name], outcomes)]
            sub = ex.submit(run_job, *args, j.kind, j.resources.cpus)
            log(f"started  {j.name}" + (f" (retry {attempt})" if attempt else ""))
            running.append((j, attempt, sub, time.perf_counter()))
        finished = [r for r in running if launcher == "debug" or r[2].done()]
        if not finished:
            time.sleep(POLL_S)
            continue
        for r in finished:
            running.remove(r)
            j, attempt, sub, t0 = r
            o = outcomes[j.name]
            o.attempts = attempt + 1
            try:
                o.result = sub.result()
            except Exception as e:  # noqa: BLE001 (a job's failure is reported)
                o.error = f"{type(e).__name__}: {str(e)[-1500:]}"
                if attempt < retries:
                    log(f"failed   {j.name} (attempt {attempt + 1}); retrying")
                    queue.append((j, attempt + 1))
                else:
                    o.status = "failed"
                    log(f"FAILED   {j.name} after {o.attempts} attempts: {o.error}")
                continue
            o.status, o.error = "done", ""
            o.wall_s = round(time.perf_counter() - t0, 1)
            log(f"done     {j.name} ({o.wall_s:.0f} s)")
