"""Kill a writer after its N-th filesystem call, for every N.

Run as ``python tests/data/_kill.py ROOT STRIDE SCENARIO...``: prints one JSON
line with, per scenario, the number of calls the writer makes and, for every N
(every STRIDE-th before the first commit, every one from there on), what the
target held
after the kill (read the way the next run reads it, which may finish or undo an
interrupted swap) and whether a rerun then completed. The writer runs in a
forked child (this process has imported sga once, and uses no thread pool
before forking) that SIGKILLs itself right after its N-th call to one of
:data:`CALLS`: the state a power cut or ``kill -9`` at that moment leaves.
"""

from __future__ import annotations

import builtins
import io
import json
import os
import shutil
import signal
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))  # tests/: the shared helpers
from _pairs import tiny_samples  # noqa: E402

# the calls by which a writer changes what is on disk (and open, the start of
# every file written): a kill right after each is a distinct on-disk state
CALLS = (
    (os, "open"),
    (os, "replace"),
    (os, "rename"),
    (os, "fsync"),
    (os, "unlink"),
    (os, "rmdir"),
    (os, "mkdir"),
    (os, "write"),
    (builtins, "open"),
    (io, "open"),
)


WORKERS = 2  # processes that share the kill points


def _install(kill_at: int | None, counter: list[int], mark: str) -> None:
    """Wrap :data:`CALLS`: count them in ``counter[0]``, and note in
    ``counter[1]`` the first whose path holds `mark` (a swap journal: the start
    of a commit); SIGKILL after call number `kill_at`."""
    for mod, name in CALLS:
        real = getattr(mod, name)

        def wrapped(*a, _real=real, **kw):
            out = _real(*a, **kw)
            counter[0] += 1
            if not counter[1] and a and mark in str(a[0]):
                counter[1] = counter[0]
            if kill_at is not None and counter[0] >= kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            return out

        setattr(mod, name, wrapped)


def _in_child(
    fn: Callable[[], None], kill_at: int | None, mark: str = ".swap"
) -> tuple[str, list[int]]:
    """Run `fn` in a forked child; ("killed" | "exit 0" | "exit N", [calls,
    first call on a `mark` path])."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child
        os.close(r)
        counter = [0, 0]
        code = 0
        try:
            _install(kill_at, counter, mark)
            fn()
        except BaseException as e:  # noqa: BLE001 (reported through the exit code)
            sys.stderr.write(f"writer failed: {type(e).__name__}: {e}\n")
            code = 3
        os.write(w, f"{counter[0]} {counter[1]}".encode())
        os._exit(code)
    os.close(w)
    with os.fdopen(r) as f:
        calls = f.read()
    _, status = os.waitpid(pid, 0)
    counts = [int(c) for c in calls.split()] or [-1, 0]
    if os.WIFSIGNALED(status):
        return "killed", counts
    return f"exit {os.WEXITSTATUS(status)}", counts


def every_step(scenario: dict, root: Path, stride: int = 1) -> dict:
    """The kill-at-every-step loop of one scenario: ``prepare(dir)`` puts the
    old content in a folder (once: copied for every N), ``write(dir)`` writes
    the new, ``state(dir)`` says "old" or "new" (reading as the next run does)
    or raises; ``after(got)``: the states a rerun may leave after a kill left
    `got` (default: "new"); ``commit``: what the path of the commit's first
    call holds (default: a swap journal); ``temporaries``: whether a killed
    run may leave a temporary file that no later run removes (a file written
    by :func:`~sga.data.durable.atomic_write`: never under the target's name).
    With `stride` > 1, only every stride-th N is killed before the first commit
    (the calls before it write temporaries only), and every N from a few calls
    before it. Returns the report."""
    prepare, write, state = scenario["prepare"], scenario["write"], scenario["state"]
    mark = scenario.get("commit", ".swap")
    template = root / "template"
    prepare(template)

    def fresh(name: str) -> Path:
        work = root / name
        shutil.copytree(template, work, symlinks=True)
        return work

    work = fresh("count")
    how, (total, commit) = _in_child(lambda: write(work), None, mark)
    assert how == "exit 0", f"the writer fails without a kill: {how}"
    assert commit, f"the writer never touched a {mark} path"
    assert state(work) == "new"
    shutil.rmtree(work)
    first = max(1, commit - 5)
    steps = [n for n in range(1, total + 1) if n % stride == 0 or n >= first]
    seen: dict[str, int] = {}
    bad: list[dict] = []
    # the kill points are independent (a folder each): two processes share them
    # on a machine with two cores, the harness's one cost
    workers = min(WORKERS, len(os.sched_getaffinity(0)))
    part = root / "part.json"
    pids = []
    for w in range(1, workers):
        pid = os.fork()
        if pid == 0:  # a worker: its share, written for the parent
            s, b = _kill_steps(steps[w::workers], fresh, scenario)
            part.with_suffix(f".{w}").write_text(json.dumps([s, b]))
            os._exit(0)
        pids.append(pid)
    s, b = _kill_steps(steps[0::workers], fresh, scenario)
    parts = [(s, b)]
    for w, pid in enumerate(pids, start=1):
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0, f"kill worker {w} failed"
        parts.append(tuple(json.loads(part.with_suffix(f".{w}").read_text())))
    for s, b in parts:
        for k, v in s.items():
            seen[k] = seen.get(k, 0) + v
        bad += b
    bad.sort(key=lambda x: x["n"])
    return {
        "calls": total,
        "commit_from": commit,
        "killed": len(steps),
        "states": seen,
        "bad": bad,
    }


def _kill_steps(steps, fresh, scenario):  # noqa: ANN001, ANN202
    """Kill the writer at each of `steps`, read the state, rerun, check."""
    write, state = scenario["write"], scenario["state"]
    after = scenario.get("after", lambda got: {"new"})
    mark, temporaries = scenario.get("commit", ".swap"), scenario.get("temporaries")
    seen: dict[str, int] = {}
    bad = []
    for n in steps:
        work = fresh(f"kill-{n}")
        how, _ = _in_child(lambda work=work: write(work), n, mark)
        got = _state(state, work)
        seen[got] = seen.get(got, 0) + 1
        again, _ = _in_child(lambda work=work: write(work), None, mark)  # next run
        final = _state(state, work) if again == "exit 0" else again
        if how not in ("killed", "exit 0") or got not in ("old", "new"):
            bad.append({"n": n, "run": how, "after kill": got})
        elif final not in after(got):
            bad.append({"n": n, "rerun": again, "after rerun": final})
        leftovers = [
            p.name
            for p in _tree(work)
            if (".tmp" in p.name and not (temporaries and p.is_file()))
            or ".old-" in p.name
            or p.name.endswith(".swap")
        ]
        if leftovers:
            bad.append({"n": n, "left after the rerun": leftovers[:5]})
        shutil.rmtree(work)
    return seen, bad


def _state(state: Callable[[Path], str], work: Path) -> str:
    try:
        return state(work)
    except Exception as e:  # noqa: BLE001 (reported)
        return f"{type(e).__name__}: {str(e)[:300]}"


def _tree(folder: Path) -> list[Path]:
    return [Path(r) / n for r, ds, fs in os.walk(folder) for n in ds + fs]


# ---------------------------------------------------------------------------
# scenarios: one per writer


def _index(kind: str, add: bool) -> dict:
    from sga.index import Database, SceneIndex

    rng = np.random.default_rng(0)

    def scenes(t: int, first: int) -> SceneIndex:
        import torch

        idx = SceneIndex(8, 4, kind=kind, encoder="0123456789abcdef")
        mask = torch.ones(t, 3, dtype=torch.bool)
        db = Database(
            pos=torch.from_numpy(rng.standard_normal((t, 3, 3)).astype(np.float32)),
            desc=torch.from_numpy(rng.standard_normal((t, 3, 4)).astype(np.float32)),
            mask=mask,
            cls=None,
            names=[],
        )
        v = rng.standard_normal((t, 8)).astype(np.float32)
        idx.add(v, [f"s{first + i}" for i in range(t)], db)
        return idx

    old_n, new_n = 60, 75

    extra, whole = scenes(new_n - old_n, old_n), scenes(new_n, 0)

    def prepare(work: Path) -> None:
        scenes(old_n, 0).save(work / "ix")

    def write(work: Path) -> None:
        if add:  # sga.index build --add: load under the lock, extend, save
            from sga.data.durable import writer_lock

            with writer_lock(work / "ix"):
                idx = SceneIndex.load(work / "ix")
                idx.extend(extra)
                idx.save(work / "ix")
        else:  # sga.index build --overwrite: a new index in place of the old
            whole.save(work / "ix", overwrite=True)

    def state(work: Path) -> str:
        idx = SceneIndex.load(work / "ix")
        names = idx.names_of(list(range(len(idx))))
        idx.vectors()  # every array is readable and checked
        if kind == "hnsw" and len(idx) == new_n:
            assert idx.links is not None and len(idx.links) == new_n
        want = {old_n: "old", new_n: "new", 2 * new_n - old_n: "added twice"}
        expect = [f"s{i}" for i in range(new_n)]
        assert names == (expect + expect[old_n:])[: len(idx)], names[:3]
        return want[len(idx)]

    def after_rerun(got: str) -> set[str]:  # an add that landed, added again
        return {"added twice"} if add and got == "new" else {"new"}

    return {"prepare": prepare, "write": write, "state": state, "after": after_rerun}


def _shard() -> dict:
    from sga.data.cache import Shard, write_shard

    def prepare(work: Path) -> None:
        write_shard(
            tiny_samples(2, 0), work / "shard", 1.0, 2, None, "f2s", "self", "old"
        )

    def write(work: Path) -> None:
        write_shard(
            tiny_samples(3, 1), work / "shard", 1.0, 2, None, "f2s", "self", "new"
        )

    def state(work: Path) -> str:
        return {2: "old", 3: "new"}[len(Shard(work / "shard"))]

    return {"prepare": prepare, "write": write, "state": state}


def _cache() -> dict:
    import pickle

    from sga.data.cache import PairCache, SourceFile, build_cache

    def prepare(work: Path) -> None:
        work.mkdir(parents=True)
        for i in range(2):
            p = work / f"data_list_self_matching_{i}_0.pkl"
            p.write_bytes(pickle.dumps(tiny_samples(2 + i, i)))
            os.utime(p, (1e9, 1e9))  # the shard names hash the mtime: fixed

    def write(work: Path) -> None:
        srcs = [
            SourceFile(work / f"data_list_self_matching_{i}_0.pkl", "f2s", "self")
            for i in range(2)
        ]
        build_cache(srcs, work / "cache", 1.0, progress=False)

    def state(work: Path) -> str:
        from sga.data.durable import is_complete

        cache = work / "cache"
        done = [
            d for d in (cache.iterdir() if cache.exists() else []) if is_complete(d)
        ]
        for d in done:
            PairCache([d])  # a shard that says it is complete must be whole
        if len(done) == 2 and (cache / "index.json").exists():
            return "new"
        return "old"  # nothing, or some shards: the next run converts the rest

    return {"prepare": prepare, "write": write, "state": state}


def _reedge() -> dict:
    from sga.data.cache import PairCache, reedge_cache, write_shard
    from sga.data.durable import is_complete

    def prepare(work: Path) -> None:
        for i in range(2):
            d = work / "src" / f"shard{i}"
            write_shard(tiny_samples(2 + i, i), d, 1.0, 2, None, "f2s", "self", "x")
            os.utime(d / "info.json", (1e9, 1e9))  # the copies' names hash it

    def write(work: Path) -> None:
        srcs = [work / "src" / f"shard{i}" for i in range(2)]
        reedge_cache(srcs, work / "cache", 3, 2.0, progress=False)

    def state(work: Path) -> str:
        done = [d for d in (work / "cache").glob("*") if is_complete(d)]
        for d in done:  # a copy that says it is complete must be whole, re-edged
            assert PairCache([d]).shards[0].info["k"] == 3
        return "new" if len(done) == 2 else "old"

    return {"prepare": prepare, "write": write, "state": state}


def _synth() -> dict:
    from sga.data.durable import is_complete, recover, writer_lock
    from sga.data.synth import generate

    small = dict(n_train=1, n_val=0, n_test=0, traj_len=12, frames_per_scan=2)
    small.update(subscans_per_pair=1, layout="compact")

    def prepare(work: Path) -> None:
        generate(work / "ds", seed=0, preset="tiny", progress=False, **small)

    def write(work: Path) -> None:
        generate(
            work / "ds", seed=1, preset="tiny", progress=False, overwrite=True, **small
        )

    def state(work: Path) -> str:
        out = work / "ds"
        with writer_lock(out):  # what generate() does first
            recover(out)
        assert is_complete(out), sorted(p.name for p in out.parent.iterdir())
        desc = json.loads((out / "meta_data" / "generator.json").read_text())
        return {0: "old", 1: "new"}[desc["seed"]]

    return {"prepare": prepare, "write": write, "state": state}


def _graph_file(form: str) -> dict:
    """sga.align --out-dsg / write_scene_graph: one file, replaced atomically."""
    from _pairs import tiny_graph
    from sga.data.io import read_scene_graph, write_scene_graph

    name = {"topology_map": "g.json", "spark_dsg": "g.sparkdsg"}[form]

    def prepare(work: Path) -> None:
        work.mkdir(parents=True)
        write_scene_graph(tiny_graph(4, 0), work / name)

    def write(work: Path) -> None:
        write_scene_graph(tiny_graph(7, 1), work / name)

    def state(work: Path) -> str:
        return {4: "old", 7: "new"}[read_scene_graph(work / name).num_nodes]

    return {
        "prepare": prepare,
        "write": write,
        "state": state,
        "commit": ".tmp",
        "temporaries": True,
    }


def _line_log() -> dict:
    """sga.relocalize --out FILE --append: whole lines, the earlier ones kept."""
    from sga.data.durable import line_log

    old = [json.dumps({"frame": i}) for i in range(3)]
    new = [json.dumps({"frame": i, "pad": "x" * 5000}) for i in range(3, 9)]

    def prepare(work: Path) -> None:
        work.mkdir(parents=True)
        (work / "a.jsonl").write_text("\n".join(old) + "\n")

    def write(work: Path) -> None:
        with line_log(work / "a.jsonl", append=True) as put:
            for line in new:
                put(line)

    def state(work: Path) -> str:
        lines = (work / "a.jsonl").read_text().splitlines()
        assert lines[:3] == old and all(json.loads(x) for x in lines), lines[-1][:80]
        assert all(x in new for x in lines[3:]), "a new line that was not written"
        return "old" if len(lines) == 3 else "new"

    def after(got: str) -> set[str]:
        return {"new"}  # the rerun appends all of its lines after the whole ones

    return {
        "prepare": prepare,
        "write": write,
        "state": state,
        "after": after,
        "commit": "a.jsonl",
    }


SCENARIOS = {
    "index-add": lambda: _index("flat", add=True),
    "index-overwrite": lambda: _index("flat", add=False),
    "index-hnsw-add": lambda: _index("hnsw", add=True),
    "index-ivf-add": lambda: _index("ivf", add=True),
    "shard": _shard,
    "cache": _cache,
    "reedge": _reedge,
    "synth": _synth,
    "topology-file": lambda: _graph_file("topology_map"),
    "spark-file": lambda: _graph_file("spark_dsg"),
    "line-log": _line_log,
}


def main(argv: list[str]) -> dict:
    """``ROOT STRIDE SCENARIO...``: run each scenario under ROOT/<name>."""
    root, stride = Path(argv[0]), int(argv[1])
    return {
        name: every_step(SCENARIOS[name](), root / name, stride) for name in argv[2:]
    }


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:])))
