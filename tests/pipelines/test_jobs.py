"""Experiment jobs on submitit (sga.pipelines.jobs): cache keys, dependency
order, a killed worker retried, cached results reused, failures reported."""

from __future__ import annotations

from pathlib import Path

import pytest

from sga.pipelines.jobs import (
    Job,
    Resources,
    job_keys,
    launch,
    plan_order,
    sbatch_script,
)

HERE = Path(__file__).parent


@pytest.fixture
def cmd_env(monkeypatch):
    """The job command (tests/pipelines/_job_cmd.py) importable by the workers."""
    monkeypatch.setenv("PYTHONPATH", str(HERE))


def two_jobs(tmp_path: Path, *first: str) -> list[Job]:
    log = str(tmp_path / "runs.txt")
    one = Resources(cpus=1)
    return [
        Job("a", "_job_cmd", ("@out", log, *first), resources=one),
        Job("b", "_job_cmd", ("@out", log, "--read", "@job:a"), resources=one),
    ]


def test_keys_follow_the_command_the_config_bytes_and_the_dependencies(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("x: 1\n")
    jobs = [
        Job("fit", "sga.fit", ("fit", "--config", "c.yaml")),
        Job("eval", "sga.evaluate", ("--ckpt", "@job:fit")),
    ]
    k1 = job_keys(jobs, tmp_path)
    assert k1["fit"].startswith("fit-") and k1["eval"] != k1["fit"]
    cfg.write_text("x: 2\n")  # the config changed: the fit and its evaluation
    k2 = job_keys(jobs, tmp_path)
    assert k2["fit"] != k1["fit"] and k2["eval"] != k1["eval"]
    assert job_keys(jobs, tmp_path) == k2  # and nothing else does
    assert [[j.name for j in w] for w in plan_order(jobs[::-1])] == [["fit"], ["eval"]]
    with pytest.raises(ValueError, match="cycle"):
        job_keys([Job("x", "m", ("@job:y",)), Job("y", "m", ("@job:x",))], tmp_path)
    with pytest.raises(ValueError, match="lacks"):
        job_keys([Job("x", "m", ("@job:nobody",))], tmp_path)


def test_a_killed_worker_is_retried_and_a_rerun_reuses_every_result(tmp_path, cmd_env):
    jobs = two_jobs(tmp_path, "--kill-worker-once", str(tmp_path / "killed"))
    lines: list[str] = []
    out = launch(jobs, tmp_path / "cache", "local", workers=2, log=lines.append)
    a, b = out
    assert (a.status, a.attempts) == ("done", 2), a  # killed once, then done
    assert (b.status, b.attempts) == ("done", 1), b
    assert any("retrying" in x for x in lines)
    runs = (tmp_path / "runs.txt").read_text().split()
    assert len(runs) == 3  # a, a again, b
    got = (Path(b.result) / "result.txt").read_text().split()
    assert got == [Path(a.folder).name, Path(b.folder).name]  # b read a's result
    again = launch(jobs, tmp_path / "cache", "local", workers=2, log=lines.append)
    assert [o.status for o in again] == ["cached", "cached"]
    assert len((tmp_path / "runs.txt").read_text().split()) == 3  # nothing re-ran


def test_a_job_that_keeps_failing_is_reported_and_blocks_what_needs_it(
    tmp_path, cmd_env
):
    lines: list[str] = []
    a, b = launch(
        two_jobs(tmp_path, "--fail"), tmp_path / "c", "local", log=lines.append
    )
    assert (a.status, a.attempts) == ("failed", 2) and "exited 3" in a.error
    assert "log.txt" in a.error
    assert b.status == "blocked" and "needs a" in b.error
    assert any(x.startswith("FAILED") for x in lines)
    planned = launch(two_jobs(tmp_path), tmp_path / "d", "debug", dry_run=True)
    assert [o.status for o in planned] == ["planned", "planned"]
    assert not (tmp_path / "d" / "jobs").exists()  # a dry run runs nothing


def test_the_slurm_script_asks_for_the_jobs_resources(tmp_path):
    job = Job("fit", "sga.fit", (), resources=Resources(8, 1, 64, 600))
    text = sbatch_script(job, tmp_path)
    for flag in (
        "#SBATCH --cpus-per-task=8",
        "#SBATCH --gpus-per-node=1",
        "#SBATCH --mem=64GB",
        "#SBATCH --time=600",
        "#SBATCH --job-name=sga-fit",
    ):
        assert flag in text, text
    cpu = sbatch_script(Job("e", "sga.evaluate", ()), tmp_path)
    assert "--gpus-per-node" not in cpu


def test_the_local_executor_gets_the_jobs_time_limit(tmp_path):
    from sga.pipelines.jobs import executor

    ex = executor("local", tmp_path, Resources(timeout_min=90), "fit")
    assert ex.parameters["timeout_min"] == 90  # submitit's default is 5 minutes


def test_a_done_record_that_is_not_one_makes_the_job_run_again(tmp_path):
    from sga.pipelines.jobs import read_done

    (tmp_path / "done.json").write_text('{"result": "x", "wall_s": 1.5}')
    assert read_done(tmp_path) == {"result": "x", "wall_s": 1.5}
    for text in ("{", "[1]", '{"result": 3, "wall_s": 1}', '{"result": "x"}', "NaN"):
        (tmp_path / "done.json").write_text(text)
        assert read_done(tmp_path) is None, text
    assert read_done(tmp_path / "absent") is None
