"""Command line: ``python -m covis_lightning {fit,validate,test,predict} -c experiments/X.yaml``.

A LightningCLI over ``CoVisModel`` and ``CoVisionDataModule`` (no subclass mode); this module is
the wiring, each piece with its own home:

- ``-c FILE`` expanded over the file's ``extends:`` bases (``config_files.expand_args``);
  omegaconf parser mode (``${oc.env:COVIS_GIBSON_ROOT,data/covision/gvgg}`` works in any file);
- ``data.mode -> model.mode``, ``data.image_size -> model.image_size`` and
  ``model.backbone -> data.patch_size`` linked, so they can never disagree; seed 2026 by default;
- ``--ckpt_path``: the checkpoint's hparams merged into the config (``checkpoint_merge``);
- the callbacks every run gets and their option groups (``run_callbacks``: ModelCheckpoint on
  ``val/auc_per_graph``, optional early stopping, the test's analysis report, progress, save on
  signal, resume, W&B summaries); CSVLogger by default;
- the resolved config saved into each run's own log dir and the W&B run config
  (``training.config_saver.RunConfigSaver``);
- inputs checked before the (minutes-long) weights load, and every input error one
  ``covis_lightning: error:`` line (exit status 2).
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import sys
from pathlib import Path
from typing import Any

from lightning.pytorch.cli import LightningArgumentParser, LightningCLI
from lightning.pytorch.loggers import CSVLogger

from covis_lightning.backbone import PRESETS
from covis_lightning.backbone.precision import check_trainer_precision
from covis_lightning.checkpoint_merge import merge_checkpoint
from covis_lightning.config_files import add_extends_option, expand_args
from covis_lightning.errors import USER_ERRORS, ConfigError, InputError
from covis_lightning.model.checkpoint_fit import check_init_head_from
from covis_lightning.model.module import CoVisModel
from covis_lightning.run_callbacks import (
    FIT_ONLY_OPTIONS,
    TEST_ONLY_OPTIONS,
    add_callback_options,
    adjust_checkpoints,
    run_callbacks,
)
from covis_lightning.training.config_saver import RunConfigSaver
from covis_lightning.training.run_continuation import continue_metrics_csv
from covis_lightning.training.settings import check_run_settings

log = logging.getLogger(__name__)

DEFAULT_SEED = 2026


# --------------------------------------------------------------------------- the CLI
PROG = "python -m covis_lightning"


def hide_options(parser: LightningArgumentParser, keys: tuple[str, ...]) -> None:
    """Leave ``keys`` (and everything under them) out of ``--help``; they still parse."""
    for action in parser._actions:
        dest = action.dest
        if any(dest == key or dest.startswith(key + ".") for key in keys):
            action.help = argparse.SUPPRESS


class CoVisCLI(LightningCLI):
    """LightningCLI with Co-VGGT's links, defaults and checkpoint handling (see module doc)."""

    def init_parser(self, **kwargs: Any) -> LightningArgumentParser:
        # build_cli names each subcommand's parser (covis_subcommand); the main parser gets --version
        subcommand = kwargs.pop("covis_subcommand", None)
        parser = super().init_parser(**kwargs)
        parser.covis_subcommand = subcommand  # type: ignore[attr-defined]  # read by add_arguments_to_parser
        if subcommand is None:
            from covis_lightning import __version__

            parser.add_argument("--version", action="version", version=f"covis_lightning {__version__}")
        return parser

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        add_extends_option(parser)
        parser.link_arguments("data.mode", "model.mode")
        parser.link_arguments("data.image_size", "model.image_size")
        parser.link_arguments("model.backbone", "data.patch_size", compute_fn=backbone_patch_size)
        add_callback_options(parser)
        # validate / test / predict still ACCEPT a fit's options (a fit's saved config.yaml must load
        # there); their help does not list them. Only this CLI's own groups: a hidden option is also left
        # out of the parsed config, and the model / data / trainer arguments must all reach their classes.
        subcommand = getattr(parser, "covis_subcommand", None)
        if subcommand in ("validate", "test", "predict"):
            hide_options(parser, FIT_ONLY_OPTIONS + (TEST_ONLY_OPTIONS if subcommand != "test" else ()))

    def parse_arguments(self, parser: LightningArgumentParser, args) -> None:
        # main() always hands over the extends-expanded argv on purpose; Lightning's warning
        # about ``args`` next to a non-empty sys.argv would otherwise print on every command.
        self.config = parser.parse_args(args)
        # The --ckpt_path merge (checkpoint_merge.py) runs here, before LightningCLI's own merge, which
        # would let the checkpoint win on every field: the file is taken out of the config and put
        # back in before_instantiate_classes (public hooks both), so the Trainer still resumes from it.
        subcommand = self.config.get("subcommand")
        self._ckpt_path = None
        if subcommand:
            defaults = self._subcommand_parsers[subcommand].get_defaults().model
            self._ckpt_path = merge_checkpoint(self.config[subcommand], subcommand, defaults)

    def instantiate_classes(self) -> None:
        # A model / data argument the constructors reject is a config error: report the constructor's
        # message (it names the field) as one line instead of a traceback through jsonargparse.
        try:
            super().instantiate_classes()
        except ValueError as err:
            if isinstance(err, InputError):
                raise
            raise ConfigError(str(err)) from err

    def _set_seed(self) -> None:
        # The first step after parsing (Lightning seeds here, before before_instantiate_classes):
        # trainer.*, seed_everything and early_stopping values that cannot give a meaningful run are
        # one line naming the key here, not numpy's or Lightning's traceback later.
        check_run_settings(self.config[self.subcommand] if self.subcommand else self.config)
        super()._set_seed()

    def before_instantiate_classes(self) -> None:
        subcommand = self.config.get("subcommand")
        if subcommand is None:
            return
        cfg = self.config[subcommand]
        if self._ckpt_path is not None:
            cfg["ckpt_path"] = self._ckpt_path  # the Trainer resumes from it (see parse_arguments)
        try:  # before the (minutes-long) weights load; the model checks it again for API users
            check_trainer_precision(cfg.trainer.get("precision"))
        except ValueError as err:
            raise ConfigError(str(err)) from None
        check_head_run(subcommand, cfg)
        check_inputs_exist(subcommand, cfg.data, cfg.model)  # before the (minutes-long) weights load
        check_init_head_from(subcommand, cfg, resuming=self._ckpt_path is not None)

    def before_fit(self) -> None:
        # a resume in the checkpoint's own run folder keeps that run's metrics.csv rows
        continue_metrics_csv(self.trainer, self._ckpt_path)

    def _predicts_to_own_dir(self) -> bool:
        model = getattr(self, "model", None)
        return self.subcommand == "predict" and bool(getattr(model, "hparams", {}).get("predict_dir"))

    def instantiate_trainer(self, **kwargs: Any):
        trainer_cfg = self._get(self.config_init, "trainer", default={})
        kwargs["callbacks"] = run_callbacks(
            self.subcommand,
            trainer_cfg,
            getattr(self, "model", None),
            early_stopping=self._get(self.config_init, "early_stopping", default=None),
            analysis=self._get(self.config_init, "analysis", default=None) or {},
        )
        if self._predicts_to_own_dir():
            # predict with model.predict_dir writes nothing else: no logger, so no empty
            # runs/<name>/version_N per call (predict.json there records the model and settings)
            kwargs["logger"] = False
        trainer = super().instantiate_trainer(**kwargs)
        adjust_checkpoints(trainer, banked=getattr(getattr(self, "model", None), "is_bank", False))
        return trainer


# --------------------------------------------------------------------------- checks before the model is built
def check_head_run(subcommand: str, cfg: Any) -> None:
    """What the configured heads cannot do, as one line each, before the weights load (the rules
    live in model/bank.py; the model asks them again for API users)."""
    from covis_lightning.model.bank import check_bank_limits, check_trains_something, resolve_bank

    bank = cfg.model.get("bank")
    try:
        specs = resolve_bank(bank, cfg.model)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if bank is not None:
        check_bank_limits(subcommand, cfg.model.get("finetune_blocks", 0))
    if subcommand == "fit":
        check_trains_something(specs, single=bank is None)


def check_inputs_exist(subcommand: str, data: Any, model: Any) -> None:
    """Dataset roots, split file, predict folder (every photo decoded) and predict_dir are checked
    before the model is built: a typo in a path or a corrupt photo must not cost a 5 GB weights
    download first. Paths are read as the data module reads them ("~" is the home folder)."""
    from covis_lightning.data.reader import check_images_decode, expand_roots, list_images

    predict_folder = data.get("predict_folder")
    if subcommand == "predict" and predict_folder:
        folder = Path(predict_folder).expanduser()
        # missing, a file, unusable names, unreadable photos: one line saying which. The data
        # module's own check then finds every photo already decoded (no second decode).
        check_images_decode(folder, list_images(folder))
    elif not data.get("synthetic_if_missing"):
        for key in ("train_roots", "val_roots", "test_roots"):
            if data.get(key):
                expand_roots(list(data[key]))  # DataFormatError naming the missing root
        split_file = data.get("split_file")
        if split_file and not Path(split_file).expanduser().is_file():
            raise ConfigError(f"data.split_file {split_file}: no such file")
    predict_dir = model.get("predict_dir") if subcommand == "predict" else None
    if predict_dir:
        from covis_lightning.model.predict_writer import check_predict_dir

        check_predict_dir(Path(predict_dir).expanduser())  # a file, or a user folder predict would replace


def backbone_patch_size(preset: str) -> int:
    """The patch size of a backbone preset (data.patch_size is linked to it). An unknown preset gets
    VGGT's 14 here: the model then refuses the preset with its own one-line error."""
    return int(PRESETS.get(preset, {}).get("patch_size", 14))


def _datamodule_class():
    from covis_lightning.data import CoVisionDataModule

    return CoVisionDataModule


def build_cli(args: list[str] | None, run: bool = True) -> CoVisCLI:
    """The CLI object (``run=False`` only parses and instantiates; used by tests)."""
    args = sys.argv[1:] if args is None else list(args)
    mode = {"parser_mode": "omegaconf"}
    return CoVisCLI(
        CoVisModel,
        _datamodule_class(),
        save_config_callback=RunConfigSaver,
        seed_everything_default=DEFAULT_SEED,
        parser_kwargs={
            **mode,
            "prog": PROG,
            **{name: {**mode, "covis_subcommand": name} for name in LightningCLI.subcommands()},
        },
        # configure_optimizers builds one parameter group per head (model/bank.py): an --optimizer from
        # the command line would replace it and couple the heads, so LightningCLI adds none
        auto_configure_optimizers=False,
        trainer_defaults={
            "logger": {
                "class_path": f"{CSVLogger.__module__}.CSVLogger",
                "init_args": {"save_dir": "runs", "name": "covis"},
            }
        },
        args=expand_args(args, tuple(LightningCLI.subcommands())),
        run=run,
    )


def configure_logging() -> None:
    """Show the package's INFO lines (where predict wrote, what it chose, ...) on stderr.

    Only when nothing else configured logging: with a root handler (an application's own
    ``logging.basicConfig``, pytest's capture) the records propagate there instead.
    """
    package = logging.getLogger("covis_lightning")
    if package.level == logging.NOTSET:
        package.setLevel(logging.INFO)
    if not logging.getLogger().handlers and not any(isinstance(h, logging.StreamHandler) for h in package.handlers):
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        package.addHandler(handler)


def main(args: list[str] | None = None) -> CoVisCLI:
    """Run the CLI; a configuration problem exits with status 2 and one ``error:`` line."""
    configure_logging()
    failed = True
    try:
        cli = build_cli(args)
        failed = False
        return cli
    except USER_ERRORS as err:  # bad input: one line naming it (COVIS_DEBUG=1 shows the traceback)
        if os.environ.get("COVIS_DEBUG"):
            raise
        # one write (not print's two): DDP ranks printing at once must not interleave their lines
        sys.stderr.write(f"covis_lightning: error: {one_message(err)}\n")
        if getattr(err, "every_rank", False):
            _wait_for_every_rank()
        raise SystemExit(2) from None
    except OSError as err:
        # A path Lightning itself creates (the logger's run folder, a checkpoint dirpath) that is
        # not writable or has a FILE where a folder belongs: the environment's fault, one line naming it.
        if os.environ.get("COVIS_DEBUG") or err.errno not in _PATH_ERRNOS or not err.filename:
            raise
        print(f"covis_lightning: error: cannot use {err.filename}: {os.strerror(err.errno)}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        finish_wandb_run(failed)


def _wait_for_every_rank() -> None:
    """An error every DDP rank raised at once (they agreed on it): wait until each has printed it.
    Lightning's launcher SIGKILLs rank 0 as soon as another rank's process exits non-zero, so a
    rank 1 that exited first would leave rank 0 killed before its line (exit status 137)."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def finish_wandb_run(failed: bool) -> None:
    """End this command's W&B run. Lightning's WandbLogger leaves it open until the process
    exits, so a second ``main()`` in one process (a notebook, an in-process sweep agent, a
    resume) would silently log into the first command's run instead of its own."""
    wandb = sys.modules.get("wandb")
    if wandb is not None and getattr(wandb, "run", None) is not None:
        wandb.finish(exit_code=1 if failed else 0)


_PATH_ERRNOS = {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.ENOTDIR, errno.EISDIR}


def one_message(err: BaseException) -> str:
    """The error's own message. An error raised in a DataLoader worker reaches the main process
    re-created with the worker's whole traceback as its text; keep only the original message."""
    text = str(err)
    if "Original Traceback" not in text:
        return text
    last = [line for line in text.splitlines() if line.strip()][-1]
    name = type(err).__name__
    head, sep, rest = last.partition(": ")
    return rest if sep and head.split(".")[-1] == name else last


__all__ = ["main", "build_cli", "CoVisCLI", "ConfigError"]
