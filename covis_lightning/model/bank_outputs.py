"""What a head bank run produces per head: its best epoch, exported head checkpoints and the
end-of-run summary table (each head's plateau schedule is ``training.Plateau``).

- ``BankRecorder``: per head, the best epoch by its own ``val/<head>/auc_per_graph`` and that
  epoch's metrics; ``checkpoints/heads/<head>/{best,last}.ckpt`` written as ordinary head
  checkpoints (the single-head layout and hparams, so ``test`` / ``predict`` load them with the
  matching row config), all heads at once per save: staged, then swapped in (``io.atomic_save``);
  ``bank_summary_<stage>.{md,csv}`` in the run dir (and a W&B Table when a WandbLogger is
  attached) with one row per head.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from covis_lightning.io import atomic_save, atomic_write_text, save_torch_file
from covis_lightning.metrics.collection import MONITORED_METRIC
from covis_lightning.run_folder import is_fast_dev_run, run_dir

if TYPE_CHECKING:
    from lightning.pytorch import Trainer

    from covis_lightning.model.bank import HeadBank

# head name -> that head as an ordinary head checkpoint (CoVisModel.export_head_checkpoint)
ExportHead = Callable[[str], dict[str, Any]]

log = logging.getLogger(__name__)

# iou_floor_per_graph (the positive rate) beside IoU*: an IoU* at the floor is a head with no skill
SUMMARY_METRICS = ("iou_star_per_graph", "iou_floor_per_graph", "auc_per_graph", "auc_pooled", "ece")
SUMMARY_COLUMNS = (
    "head",
    "layers",
    "type",
    "pair_features",
    "regression_weight",
    *SUMMARY_METRICS,
    "best_epoch",
    "params",
    "head_ms_per_step",
)


class BankRecorder:
    """Per-head best epoch, exported checkpoints and summary tables of a bank run (module doc).

    It reads the model through narrow arguments only: the trainer (run folder, loggers, ranks), a
    bank head's metrics, the fit epoch, and the function exporting one head's checkpoint.
    """

    def __init__(self, bank: HeadBank) -> None:
        self.bank = bank
        self.best: dict[str, dict[str, Any]] = {}  # name -> {"epoch": int, "metrics": {short key: value}}
        # every fit validation: {"epoch": int, "heads": {name: {summary metric: value}}} (the W&B curves)
        self.epochs: list[dict[str, Any]] = []
        self._seconds: dict[str, dict[str, float]] = {}
        self._steps: dict[str, int] = {}

    # ----------------------------------------------------------------- timing
    def add_step_time(self, stage: str, seconds: dict[str, float]) -> None:
        per_stage = self._seconds.setdefault(stage, {})
        for name, value in seconds.items():
            per_stage[name] = per_stage.get(name, 0.0) + value
        self._steps[stage] = self._steps.get(stage, 0) + 1

    def ms_per_step(self, stage: str, name: str) -> float:
        steps = self._steps.get(stage, 0)
        return 1000.0 * self._seconds.get(stage, {}).get(name, 0.0) / steps if steps else math.nan

    # ----------------------------------------------------------------- eval / fit ends
    def end_eval(
        self,
        trainer: Trainer,
        stage: str,
        computed: dict[str, dict[str, float]],
        fit_epoch: int | None,
        export: ExportHead,
    ) -> None:
        """One evaluation's metrics per head (``{stage}/<head>/<metric>`` keys). ``fit_epoch``: the
        epoch of a validation inside a fit (best epochs, exported checkpoints), None for validate /
        test (a summary table)."""
        short = {name: _short(values, f"{stage}/{name}") for name, values in computed.items()}
        if stage == "val" and fit_epoch is not None:
            epoch = int(fit_epoch)
            improved = []
            for name, values in short.items():
                value = values.get(MONITORED_METRIC, math.nan)
                best = self.best.get(name)
                if math.isfinite(value) and (best is None or value > best["metrics"][MONITORED_METRIC]):
                    self.best[name] = {"epoch": epoch, "metrics": values}
                    improved.append(name)
            self._export(trainer, improved, export)
            heads = {name: {k: values.get(k, math.nan) for k in SUMMARY_METRICS} for name, values in short.items()}
            self.epochs = [e for e in self.epochs if e["epoch"] != epoch] + [{"epoch": epoch, "heads": heads}]
            return
        if not is_fast_dev_run(trainer):  # validate / test of a bank (e.g. all zero-shot layer ranges)
            rows = {name: {"epoch": None, "metrics": values} for name, values in short.items()}
            self._write_summary(trainer, "validate" if stage == "val" else stage, rows, time_stage=stage)

    def end_fit(self, trainer: Trainer) -> None:
        if is_fast_dev_run(trainer):
            return
        self._write_summary(trainer, "fit", self.best, time_stage="train")
        if trainer.is_global_zero:
            self._log_head_curves(trainer)

    def _log_head_curves(self, trainer: Trainer) -> None:
        """One W&B chart per summary metric, a line per head over the fit's epochs
        (``bank/val_<metric>``). W&B draws one panel per logged KEY, so the per-head keys
        ``val/<head>/<metric>`` give a panel per head and metric; these charts put the heads of one
        metric side by side, the comparison a bank is run for."""
        wandb_loggers = _wandb_loggers(trainer)
        if not wandb_loggers or not self.epochs:
            return
        import wandb

        names = self.bank.names()
        xs = [e["epoch"] for e in self.epochs]
        charts = {
            f"bank/val_{metric}": wandb.plot.line_series(
                xs=xs,
                ys=[[e["heads"].get(name, {}).get(metric, math.nan) for e in self.epochs] for name in names],
                keys=names,
                title=f"val {metric} per head",
                xname="epoch",
            )
            for metric in SUMMARY_METRICS
        }
        for logger in wandb_loggers:
            logger.experiment.log(charts)

    # ----------------------------------------------------------------- checkpoints
    def checkpoint_dir(self, trainer: Trainer) -> Path:
        callback = getattr(trainer, "checkpoint_callback", None)
        dirpath = getattr(callback, "dirpath", None)
        root = Path(dirpath) if dirpath else run_dir(trainer) / "checkpoints"
        return root / "heads"

    def _export(self, trainer: Trainer, improved: list[str], export: ExportHead) -> None:
        if is_fast_dev_run(trainer) or trainer.sanity_checking:
            return
        folder = self.checkpoint_dir(trainer)  # collective: every rank resolves it
        if not trainer.is_global_zero:
            return

        def write_set(staging: Path) -> None:
            for name in self.bank.names():
                if self.bank[name].zero_shot:
                    continue
                ckpt = export(name)
                (staging / name).mkdir(parents=True)
                save_torch_file(ckpt, staging / name / "last.ckpt", shown_as=folder / name / "last.ckpt")
                if name in improved:
                    save_torch_file(ckpt, staging / name / "best.ckpt", shown_as=folder / name / "best.ckpt")
                elif (folder / name / "best.ckpt").is_file():  # an earlier epoch's best, unchanged
                    _link_or_copy(folder / name / "best.ckpt", staging / name / "best.ckpt")

        # Complete-or-nothing per save (the single head's last.ckpt is one atomic file): every head is
        # staged, then the whole heads/ folder is swapped in, so a kill or a full disk mid-export leaves
        # the previous complete set, never a: best+last, b: last only, c: nothing.
        atomic_save(folder, write_set)

    # ----------------------------------------------------------------- summary
    def rows(self, records: dict[str, dict[str, Any]], time_stage: str) -> list[dict[str, Any]]:
        out = []
        for name in self.bank.names():
            head = self.bank[name]
            record = records.get(name) or {}
            metrics = record.get("metrics") or {}
            out.append(
                {
                    "head": name,
                    # one type per column (a W&B Table refuses a column mixing types): a one-layer head's
                    # layers may be the int 24 in YAML while a range is the string "14-24"
                    "layers": str(head.spec.layers),
                    "type": head.spec.head,
                    "pair_features": head.spec.pair_features,
                    "regression_weight": float(head.spec.regression_weight),
                    **{k: metrics.get(k, math.nan) for k in SUMMARY_METRICS},
                    "best_epoch": record.get("epoch"),
                    "params": int(head.num_parameters()),
                    "head_ms_per_step": float(self.ms_per_step(time_stage, name)),
                }
            )
        return out

    def _write_summary(self, trainer: Trainer, stage: str, records: dict[str, dict[str, Any]], time_stage: str) -> None:
        root = run_dir(trainer)  # collective
        if not trainer.is_global_zero:
            return
        rows = self.rows(records, time_stage)
        metric_stage = "test" if stage == "test" else "val"
        md = [
            f"# Head bank summary ({stage}; metrics: {metric_stage}, each head at its own best epoch)"
            if stage == "fit"
            else f"# Head bank summary ({stage})",
            "",
            "| " + " | ".join(SUMMARY_COLUMNS) + " |",
            "|" + "---|" * len(SUMMARY_COLUMNS),
        ]
        md += ["| " + " | ".join(_cell(row[c]) for c in SUMMARY_COLUMNS) + " |" for row in rows]
        md += [
            "",
            "head_ms_per_step: wall time of the head's own forward (embedder, pair features, head) per "
            f"{time_stage} step; the shared backbone pass and backward are not in it.",
        ]
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=list(SUMMARY_COLUMNS), lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({c: "" if row[c] is None else row[c] for c in SUMMARY_COLUMNS})
        atomic_write_text(root / f"bank_summary_{stage}.md", "\n".join(md) + "\n")
        atomic_write_text(root / f"bank_summary_{stage}.csv", buffer.getvalue())
        log.info("head bank summary written to %s", root / f"bank_summary_{stage}.md")
        for logger in _wandb_loggers(trainer):
            logger.log_table(
                key=f"bank_summary/{stage}",
                columns=list(SUMMARY_COLUMNS),
                data=[[row[c] for c in SUMMARY_COLUMNS] for row in rows],
            )

    # ----------------------------------------------------------------- resume
    def state_dict(self) -> dict[str, Any]:
        return {"best": self.best, "epochs": self.epochs}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best = dict(state.get("best") or {})
        self.epochs = list(state.get("epochs") or [])


def _link_or_copy(source: Path, target: Path) -> None:
    """A hard link (no second copy on disk; files here are replaced, never rewritten in place), or a copy."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


def _wandb_loggers(trainer: Trainer) -> list[Any]:
    """The trainer's WandbLoggers, matched by class name (wandb is never imported to check)."""
    return [logger for logger in trainer.loggers if type(logger).__name__ == "WandbLogger"]


def _short(values: dict[str, float], prefix: str) -> dict[str, float]:
    """{"val/l1_24/auc_per_graph": x} -> {"auc_per_graph": x}."""
    cut = len(prefix) + 1
    return {key[cut:]: float(v) for key, v in values.items() if key.startswith(prefix + "/")}


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.4f}" if abs(value) < 100 else f"{value:.0f}"
    return str(value)


__all__ = ["BankRecorder", "SUMMARY_COLUMNS"]
