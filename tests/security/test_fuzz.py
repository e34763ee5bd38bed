"""Mutation fuzz of the real released sample: every mutant either loads as valid
data or raises DataError (load + per-sample validation), never another exception
or a signal. Mutants run in batches inside memory-limited worker processes."""

from __future__ import annotations

import json
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor

import pytest
from _limits import run_limited

WORKER = textwrap.dedent(
    """
    import json, random, sys, traceback
    from sga.data.errors import DataError
    from sga.data.io import check_sample
    from sga.data.safe_pickle import loads_plain

    def mutate(raw: bytes, rng: random.Random) -> bytes:
        b = bytearray(raw)
        for _ in range(rng.choice((1, 1, 2, 4, 16))):
            op = rng.random()
            i = rng.randrange(len(b)) if b else 0
            if op < 0.4 and b:                 # flip a byte
                b[i] = rng.randrange(256)
            elif op < 0.55:                    # insert bytes
                b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
            elif op < 0.7 and b:               # delete a run
                del b[i : i + rng.randint(1, 64)]
            elif op < 0.8:                     # truncate
                del b[rng.randrange(len(b) + 1) :]
            elif op < 0.9 and len(b) > 8:      # a huge 4- or 8-byte length
                n = rng.choice((4, 8))
                b[i : i + n] = rng.choice((b"\\xff", b"\\x7f")) * n
            else:                              # splice a chunk from elsewhere
                j = rng.randrange(len(raw))
                b[i:i] = raw[j : j + rng.randint(1, 256)]
        return bytes(b)

    raw = {p: open(p, "rb").read() for p in sys.argv[3:]}
    start, count = int(sys.argv[1]), int(sys.argv[2])
    stats = {"loaded": 0, "DataError": 0, "bad": []}
    for seed in range(start, start + count):
        rng = random.Random(seed)
        name = rng.choice(sorted(raw))
        mutant = mutate(raw[name], rng)
        try:
            data = loads_plain(mutant, f"mutant-{seed}")
            if not isinstance(data, list):
                raise DataError("not a list of samples")
            for i, s in enumerate(data):
                if not isinstance(s, dict):
                    raise DataError("not a dict")
                check_sample(s, f"mutant-{seed}", i)
            stats["loaded"] += 1
        except DataError:
            stats["DataError"] += 1
        except BaseException as e:
            stats["bad"].append([seed, type(e).__name__, str(e)[:200]])
    print(json.dumps(stats))
    """
)


def _fuzz(files: list[str], total: int, workers: int = 2) -> dict:
    per = total // workers
    with ThreadPoolExecutor(workers) as pool:  # the workers run side by side
        procs = list(
            pool.map(
                lambda w: run_limited(
                    ["-c", WORKER, str(w * per), str(per), *files], timeout=1800
                ),
                range(workers),
            )
        )
    out = {"loaded": 0, "DataError": 0, "bad": []}
    for r in procs:
        assert r.returncode == 0, f"worker died: {r.returncode} {r.stderr[-3000:]}"
        s = json.loads(r.stdout.strip().splitlines()[-1])
        for k in out:
            out[k] += s[k]
    return out


def _sample_files(pkl_example) -> list[str]:
    return sorted(str(p) for p in (pkl_example / "pkl").glob("*.pkl"))


def test_1000_mutants_of_the_real_sample(pkl_example):
    out = _fuzz(_sample_files(pkl_example), 1000)
    assert not out["bad"], out["bad"][:10]
    assert out["loaded"] + out["DataError"] == 1000
    assert out["DataError"] > 100 and out["loaded"] > 10  # both outcomes occur


@pytest.mark.slow
def test_20000_mutants_of_the_real_sample(pkl_example):
    out = _fuzz(_sample_files(pkl_example), 20_000, workers=4)
    assert not out["bad"], out["bad"][:10]
    assert out["loaded"] + out["DataError"] == 20_000


if __name__ == "__main__":  # reproduce one mutant: python test_fuzz.py SEED FILES
    print(run_limited(["-c", WORKER, sys.argv[1], "1", *sys.argv[2:]]).stdout)
