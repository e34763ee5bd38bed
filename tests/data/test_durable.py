"""Crash-safe writers (sga.data.durable): replace, recover, lock; kill at every step."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from sga.data import durable
from sga.data.durable import (
    COMPLETE,
    is_complete,
    recover,
    replace_folder,
    tidy_folder,
    writer_lock,
)
from sga.data.errors import DataError

KILL = Path(__file__).with_name("_kill.py")


def content(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in folder.iterdir() if p.name != COMPLETE}


def make(folder: Path, **files: str) -> Path:
    folder.mkdir(parents=True)
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder


def test_replace_folder_swaps_in_the_new_content_and_marks_it_complete(tmp_path):
    target = make(tmp_path / "t", a="old", b="old")
    with replace_folder(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".t.tmp-")
        assert content(target) == {"a": "old", "b": "old"}  # untouched meanwhile
        (tmp / "a").write_text("new")
    assert content(target) == {"a": "new"} and is_complete(target)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".t.lock", "t"]


def test_a_failing_writer_leaves_the_old_folder_and_no_temporary(tmp_path):
    target = make(tmp_path / "t", a="old")
    with pytest.raises(KeyboardInterrupt), replace_folder(target) as tmp:
        (tmp / "a").write_text("half")
        raise KeyboardInterrupt
    assert content(target) == {"a": "old"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [".t.lock", "t"]


def journal(target: Path, new: str, old: str) -> None:
    (target.parent / f".{target.name}.swap").write_text(
        json.dumps({"new": new, "old": old})
    )


@pytest.mark.parametrize(
    "step, want",
    [
        ("journal written", "rolled forward"),  # both renames to do
        ("old put aside", "rolled forward"),  # the second rename to do
        ("new in place", "rolled forward"),  # only the cleanup to do
    ],
)
def test_recover_finishes_a_swap_from_every_step(tmp_path, step, want):
    target = make(tmp_path / "t", a="old")
    new = make(tmp_path / ".t.tmp-x", a="new")
    (new / COMPLETE).touch()
    old = tmp_path / ".t.old-y"
    journal(target, new.name, old.name)
    if step != "journal written":
        target.rename(old)
    if step == "new in place":
        new.rename(target)
    assert recover(target) == want
    assert content(target) == {"a": "new"} and is_complete(target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t"]
    assert recover(target) is None  # nothing left to do


def test_recover_rolls_back_when_the_new_folder_is_not_complete(tmp_path):
    target = tmp_path / "t"
    make(tmp_path / ".t.old-y", a="old")
    make(tmp_path / ".t.tmp-x", a="half")  # no marker: never swapped in
    journal(target, ".t.tmp-x", ".t.old-y")
    assert recover(target) == "rolled back"
    assert content(target) == {"a": "old"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t"]


@pytest.mark.parametrize(
    "doc, match",
    [
        ("{not json", "not a swap journal"),
        (json.dumps({"new": "../../etc", "old": ".t.old-y"}), "not this target's"),
        (json.dumps({"new": ".t.tmp-x"}), "not a swap journal"),
    ],
)
def test_a_journal_sga_did_not_write_is_refused(tmp_path, doc, match):
    target = make(tmp_path / "t", a="old")
    (tmp_path / ".t.swap").write_text(doc)
    with pytest.raises(DataError, match=match) as e:
        recover(target)
    assert e.value.path.endswith(".t.swap")
    assert content(target) == {"a": "old"}


def test_tidy_folder_recovers_children_and_removes_temporaries(tmp_path):
    root = tmp_path / "ix"
    make(root / "seg-0", a="kept")
    make(root / ".seg-1.tmp-abc", a="half")
    make(root / ".seg-2.old-def", a="aside")
    (root / ".index.json.k2j_x8a1.tmp").write_text("{")
    new = make(root / ".seg-3.tmp-x", a="new")
    (new / COMPLETE).touch()
    journal(root / "seg-3", new.name, ".seg-3.old-y")
    assert tidy_folder(root) == ["seg-3: rolled forward"]
    assert sorted(p.name for p in root.iterdir()) == ["seg-0", "seg-3"]


def test_the_writer_lock_is_reentrant_here_and_exclusive_across_processes(
    tmp_path, monkeypatch
):
    target = tmp_path / "t"
    with writer_lock(target), writer_lock(target):  # nested in one process
        code = f"""
            import sys
            sys.path.insert(0, {str(Path(durable.__file__).parents[2])!r})
            from sga.data import durable
            durable.LOCK_NOTICE_S = 0.1
            try:
                with durable.writer_lock({str(target)!r}, timeout=0.5):
                    print("got it")
            except durable.DataError as e:
                print("refused:", e)
        """
        r = subprocess.run(
            [sys.executable, "-c", textwrap.dedent(code)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.stdout.startswith("refused:"), r.stdout + r.stderr
        assert "another process is writing it" in r.stdout and ".t.lock" in r.stdout
        assert "waiting for another process writing" in r.stderr
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.stdout.strip() == "got it", r.stdout + r.stderr


def run_kill(tmp_path: Path, stride: int, *scenarios: str) -> dict:
    r = subprocess.run(
        [sys.executable, str(KILL), str(tmp_path), str(stride), *scenarios],
        capture_output=True,
        text=True,
        timeout=1800,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert r.returncode == 0, r.stderr[-4000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def check_kill_report(report: dict) -> None:
    for name, rep in report.items():
        assert rep["calls"] >= 6 and rep["killed"] >= 6, (name, rep)
        assert not rep["bad"], (name, rep["bad"][:5])
        # every kill left the old or the new content, and both were seen
        assert set(rep["states"]) == {"old", "new"}, (name, rep["states"])


# the writers: index --add (flat, IVF, HNSW links), index --overwrite, a shard,
# a cache conversion, re-edged copies, a synthetic dataset, a scene-graph file
# (topology map, Spark-DSG), a log of lines (sga.relocalize --out); a kill after
# every filesystem call
SMALL = (
    "shard",
    "index-add",
    "index-overwrite",
    "cache",
    "topology-file",
    "spark-file",
    "line-log",
)
LARGE = ("index-hnsw-add", "index-ivf-add", "reedge", "synth")


def test_a_kill_at_every_step_of_every_small_writer_loses_nothing(tmp_path):
    check_kill_report(run_kill(tmp_path, 1, *SMALL))


def test_a_kill_at_many_steps_of_the_larger_writers_loses_nothing(tmp_path):
    """Every 8th step while the new content is built in a temporary folder, and
    every step from just before the first swap on (the commit)."""
    check_kill_report(run_kill(tmp_path, 8, *LARGE))


@pytest.mark.slow
def test_a_kill_at_every_step_of_the_larger_writers_loses_nothing(tmp_path):
    check_kill_report(run_kill(tmp_path, 1, *LARGE))


def test_a_line_log_refuses_earlier_lines_without_append_and_mends_a_cut_line(
    tmp_path,
):
    log = tmp_path / "a.jsonl"
    with durable.line_log(log) as put:
        put('{"a": 1}')
    with pytest.raises(DataError, match="--append") as e:
        with durable.line_log(log):
            pass
    assert str(log) in str(e.value)
    log.write_text('{"a": 1}\n{"b"')  # a last line cut by another program
    with durable.line_log(log, append=True) as put:
        put('{"c": 3}\n')
    assert log.read_text() == '{"a": 1}\n{"b"\n{"c": 3}\n'
    (tmp_path / "d").mkdir()
    with pytest.raises(DataError, match="not a regular file"):
        with durable.line_log(tmp_path / "d"):
            pass


def test_a_written_file_gets_the_umask_s_permissions_or_keeps_the_old_ones(tmp_path):
    from sga.data.durable import atomic_write

    mask = os.umask(0o022)
    try:
        new = tmp_path / "new.json"
        with atomic_write(new, "w") as f:
            f.write("{}")
        assert stat.S_IMODE(new.stat().st_mode) == 0o644  # not mkstemp's 0o600
        new.chmod(0o640)
        with atomic_write(new, "w") as f:
            f.write("[]")
        assert stat.S_IMODE(new.stat().st_mode) == 0o640 and new.read_text() == "[]"
    finally:
        os.umask(mask)
