"""A tiny job command for the launcher's tests: ``python -m _job_cmd OUT LOG
[--kill-worker-once MARKER] [--fail] [--read FILE]``.

It appends a line to LOG (each run is counted), copies FILE's text into
OUT/result.txt with its own line added, and with ``--kill-worker-once`` SIGKILLs
the process that started it (the submitit worker) the first time it runs.
"""

import os
import signal
import sys
from pathlib import Path

out, log = Path(sys.argv[1]), Path(sys.argv[2])
args = sys.argv[3:]
with open(log, "a") as f:
    f.write(f"{out.name}\n")
if "--fail" in args:
    sys.exit(3)
if "--kill-worker-once" in args:
    marker = Path(args[args.index("--kill-worker-once") + 1])
    if not marker.exists():
        marker.touch()
        os.kill(os.getppid(), signal.SIGKILL)
text = ""
if "--read" in args:
    text = (Path(args[args.index("--read") + 1]) / "result.txt").read_text()
(out / "result.txt").write_text(text + out.name + "\n")
