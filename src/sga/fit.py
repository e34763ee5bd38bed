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

from sga.data.datamodule import ScanNetSGDataModule

CONFIG_DIRS = (Path.cwd() / "configs", Path(__file__).resolve().parents[2] / "configs")


def resolve_config(name: str) -> str:
    """A config path as given if it exists, else the same name under `configs/`."""
    if Path(name).exists():
        return name
    for d in CONFIG_DIRS:
        for cand in (d / name, d / f"{name}.yaml"):
            if cand.exists():
                return str(cand)
    return name  # let jsonargparse report the missing file


def resolve_config_args(argv: list[str]) -> list[str]:
    """Apply resolve_config to every `--config X`, `--config=X`, `-c X` of `argv`."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in ("--config", "-c") and i + 1 < len(argv):
            out += [a, resolve_config(argv[i + 1])]
            i += 2
            continue
        if a.startswith("--config="):
            a = "--config=" + resolve_config(a.split("=", 1)[1])
        out.append(a)
        i += 1
    return out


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


class SGACLI(LightningCLI):
    """LightningCLI with the data dimensions linked into the model and
    `--ckpt_path last` resuming the newest run of the same experiment."""

    def before_fit(self) -> None:
        cfg = self.config_init[self.subcommand]
        if cfg.get("ckpt_path") == "last":
            last = find_last_checkpoint(self.trainer)
            if last is not None:
                print(f"resuming from {last}", file=sys.stderr)
                cfg["ckpt_path"] = last

    def add_arguments_to_parser(self, parser) -> None:  # noqa: ANN001
        parser.link_arguments("data.vl_dim", "model.init_args.encoder.init_args.vl_dim")
        parser.link_arguments(
            "data.text_dim", "model.init_args.encoder.init_args.text_dim"
        )
        parser.link_arguments(
            "model.init_args.encoder.init_args.out_dim",
            "model.init_args.matcher.init_args.dim",
        )
        parser.link_arguments(
            "model.init_args.encoder.init_args.out_dim",
            "model.init_args.embedding.init_args.dim",
        )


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
