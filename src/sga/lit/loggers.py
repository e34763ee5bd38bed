"""Loggers: wandb that runs offline unless the user is logged in, never asking."""

from __future__ import annotations

import netrc
import os
from pathlib import Path
from typing import Any

from lightning.pytorch.loggers import WandbLogger as _WandbLogger


def wandb_logged_in() -> bool:
    """True when a wandb API key is available (env var or ~/.netrc entry)."""
    if os.environ.get("WANDB_API_KEY"):
        return True
    try:
        auth = netrc.netrc(Path.home() / ".netrc").authenticators("api.wandb.ai")
    except (FileNotFoundError, netrc.NetrcParseError, OSError):
        return False
    return bool(auth and auth[2])


class WandbLogger(_WandbLogger):
    """Lightning's WandbLogger, offline unless the user is logged in.

    `WANDB_MODE=offline` (or `disabled`) in the environment always wins. Offline
    runs land in `save_dir/wandb/` and can be uploaded later with `wandb sync`.

    Args:
        project: wandb project name.
        save_dir: folder for the run files.
        offline: force offline (True) or online (False); None decides from login.
        **kwargs: passed to :class:`lightning.pytorch.loggers.WandbLogger`.
    """

    def __init__(
        self,
        project: str = "sga",
        save_dir: str = "runs",
        offline: bool | None = None,
        **kwargs: Any,
    ) -> None:
        mode = os.environ.get("WANDB_MODE", "")
        if offline is None:
            offline = mode in ("offline", "disabled", "dryrun") or not wandb_logged_in()
        os.environ.setdefault("WANDB_SILENT", "true")
        Path(save_dir).mkdir(parents=True, exist_ok=True)
        super().__init__(project=project, save_dir=save_dir, offline=offline, **kwargs)
