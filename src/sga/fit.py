"""`python -m sga.fit {fit,validate,test,predict} --config CONFIG.yaml` (LightningCLI).

A bare config name (``--config h_dgsa.yaml``) that is not a path from the current
folder resolves against the repository's ``configs/`` folder. Overlays stack:
``--config h_dgsa.yaml --config debug/fast_dev_run.yaml``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from lightning.pytorch.cli import LightningCLI

from sga.checkpoint import CheckpointError, read_checkpoint
from sga.config import ARGUMENT_LINKS, resolve_config, resolve_config_args
from sga.data.datamodule import ScanNetSGDataModule

__all__ = ["SGACLI", "main", "resolve_config", "resolve_config_args"]


def find_last_checkpoint(trainer) -> str | None:  # noqa: ANN001
    """The newest `last.ckpt` of earlier runs of this experiment, or None.

    Versioned loggers put each run in a new `version_N/` folder, where Lightning's
    own `ckpt_path="last"` would look in vain; search all versions of the first
    logger's experiment (and the trainer's default root) instead.
    """
    roots = []
    if trainer.logger is not None and getattr(trainer.logger, "root_dir", None):
        roots.append(Path(trainer.logger.root_dir))
    roots.append(Path(trainer.default_root_dir))
    found = [p for r in roots if r.exists() for p in r.rglob("last*.ckpt")]
    return str(max(found, key=lambda p: p.stat().st_mtime)) if found else None


def check_checkpoint(path: str) -> None:
    """Exit 2 with the message when `path` fails :func:`sga.checkpoint.read_checkpoint`
    (untrusted class path, unreadable, newer format), before Lightning reads it."""
    try:
        read_checkpoint(path)
    except CheckpointError as e:
        print(f"sga.fit: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


class SGACLI(LightningCLI):
    """LightningCLI with the data dimensions linked into the model, checkpoints
    checked before Lightning reads them, and `--ckpt_path last` resuming the
    newest run of the same experiment."""

    def parse_arguments(self, parser, args) -> None:  # noqa: ANN001
        """Parse, then check a given `--ckpt_path` file (LightningCLI next parses
        its hyper-parameters, which would import the class paths they name)."""
        super().parse_arguments(parser, args)
        sub = self.config.get("subcommand")
        ckpt = self.config.get(sub, {}).get("ckpt_path") if sub else None
        if isinstance(ckpt, str) and ckpt not in ("last", "best") and ckpt:
            if not Path(ckpt).is_file():
                print(f"sga.fit: error: checkpoint not found: {ckpt}", file=sys.stderr)
                raise SystemExit(2)
            check_checkpoint(ckpt)

    def before_fit(self) -> None:
        cfg = self.config_init[self.subcommand]
        if cfg.get("ckpt_path") == "last":
            last = find_last_checkpoint(self.trainer)
            if last is not None:
                check_checkpoint(last)
                print(f"resuming from {last}", file=sys.stderr)
                cfg["ckpt_path"] = last

    def add_arguments_to_parser(self, parser) -> None:  # noqa: ANN001
        for source, target in ARGUMENT_LINKS:
            parser.link_arguments(source, target)


def main(argv: list[str] | None = None, run: bool = True) -> SGACLI:
    """Entry point of `python -m sga.fit`."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    os.environ.setdefault("WANDB_SILENT", "true")
    if argv is None:  # from the command line: rewrite sys.argv itself, so that
        # LightningCLI does not see two competing argument lists
        sys.argv[1:] = resolve_config_args(sys.argv[1:])
        args = None
    else:
        args = resolve_config_args(list(argv))
    return SGACLI(
        datamodule_class=ScanNetSGDataModule,
        subclass_mode_model=True,
        save_config_kwargs={"overwrite": True},
        args=args,
        run=run,
        auto_configure_optimizers=False,
    )


if __name__ == "__main__":
    main()
