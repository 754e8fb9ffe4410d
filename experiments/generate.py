"""Write the row files and sweeps of every ablation axis from experiments/axes.yaml.

    python experiments/generate.py          # (re)write them
    python experiments/generate.py --check  # exit 1 and list the files that differ

axes.yaml is the one place an axis's values live; rows, sweeps and tests all follow from it
(tests/experiments/test_axes.py runs --check). A repository script, not part of the installed
package: it imports the one package constant it needs, the checkpoint monitor, from the checkout
it lives in.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

EXPERIMENTS = Path(__file__).resolve().parent
REPO = EXPERIMENTS.parent
AXES_FILE = EXPERIMENTS / "axes.yaml"
SWEEP_PROJECT = "co-vggt"  # base/wandb.yaml logs here too: `wandb agent ENTITY/co-vggt/SWEEP_ID`


# What every sweep maximises: the checkpoint monitor, from its one definition (this checkout's
# package first, so a run from another folder or another installed version cannot disagree).
sys.path.insert(0, str(REPO))
from covis_lightning.metrics.collection import MONITOR  # noqa: E402


@dataclass
class Row:
    """One generated row file: where it lives, what it composes and sets, the paper numbers."""

    axis: str
    value: str
    coords: dict[str, str]  # the `over` values of this row, e.g. {"mode": "pairwise"}
    path: str  # relative to experiments/
    extends: list[str]  # relative to experiments/
    settings: dict[str, object]  # dotted CLI key -> value
    label: str
    paper: tuple[float, float]
    subcommand: str
    notes: list[str] = field(default_factory=list)
    compose: list[str] = field(default_factory=list)  # extra configs a run needs (relative to experiments/)
    in_sweep: bool = True

    def text(self) -> str:
        iou, auc = self.paper
        lines = [f"# {self.label}: paper IoU* / AUC {iou:.2f} / {auc:.2f}."]
        lines += [f"# {note}" for note in self.notes]
        lines.append(
            f"# Generated from experiments/axes.yaml (axis {self.axis}): edit there, then run experiments/generate.py."
        )
        here = (EXPERIMENTS / self.path).parent
        bases = [os.path.relpath(EXPERIMENTS / base, here) for base in self.extends]
        lines.append(f"extends: [{', '.join(bases)}]")
        groups: dict[str, dict[str, object]] = {}
        for key, value in self.settings.items():
            group, name = key.split(".", 1)
            groups.setdefault(group, {})[name] = value
        for group, values in groups.items():
            lines.append(f"{group}:")
            lines += [f"  {name}: {_scalar(value)}" for name, value in values.items()]
        return "\n".join(lines) + "\n"

    def command(self) -> str:
        extra = "".join(f" -c experiments/{c}" for c in self.compose)
        return f"python -m covis_lightning {self.subcommand} -c experiments/{self.path}{extra}"


def _scalar(value: object) -> str:
    """YAML scalar: strings always quoted ("24" must stay a string), numbers as written."""
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def load_axes(path: Path = AXES_FILE) -> dict[str, dict]:
    axes = yaml.safe_load(path.read_text())
    if not isinstance(axes, dict) or not axes:
        raise SystemExit(f"{path}: expected a mapping of axis name -> definition")
    for name, axis in axes.items():
        missing = {"table", "label", "row", "extends", "over", "subcommand", "values"} - set(axis)
        if missing:
            raise SystemExit(f"{path}: axis {name!r} lacks {sorted(missing)}")
        if axis["subcommand"] not in ("fit", "validate"):
            raise SystemExit(f"{path}: axis {name!r}: subcommand must be fit or validate")
    return axes


def rows_of(name: str, axis: dict) -> list[Row]:
    """Every row of one axis: the values crossed with the `over` dimensions, in file order."""
    dims = list(axis["over"])
    out = []
    for value, spec in axis["values"].items():
        for combo in itertools.product(*(axis["over"][d] for d in dims)):
            coords = dict(zip(dims, combo))
            fill = {
                "value": value,
                "value_label": spec.get("label", value),
                **{f"value_{k}": v for k, v in spec.items() if isinstance(v, str)},
                **coords,
            }
            key = "/".join(combo)
            if key not in spec.get("paper", {}):
                raise SystemExit(f"{AXES_FILE}: axis {name!r} value {value!r} has no paper number for {key!r}")
            settings = {k: v.format(**fill) if isinstance(v, str) else v for k, v in (spec.get("set") or {}).items()}
            notes = [n.format(**fill) for n in (axis.get("note"), spec.get("note")) if n]
            out.append(
                Row(
                    axis=name,
                    value=value,
                    coords=coords,
                    path=axis["row"].format(**fill),
                    extends=[e.format(**fill) for e in axis["extends"]],
                    settings=settings,
                    label=axis["label"].format(**fill).rstrip(": "),
                    paper=tuple(spec["paper"][key]),
                    subcommand=axis["subcommand"],
                    notes=notes,
                    compose=list(spec.get("compose", [])),
                    in_sweep=spec.get("sweep", True),
                )
            )
    return out


def all_rows(axes: dict[str, dict] | None = None) -> list[Row]:
    axes = load_axes() if axes is None else axes
    return [row for name, axis in axes.items() for row in rows_of(name, axis)]


def sweep_of(name: str, axis: dict) -> tuple[str, dict]:
    """(sweeps/<name>.yaml path, sweep dict): a grid over the axis's row files (+ sweep_params).

    The row files ARE the grid: `${args}` becomes `--config=experiments/<row>.yaml`, so a sweep
    run is exactly the row a user runs by hand. The W&B agent builds
    `/usr/bin/env python -m covis_lightning <fit|validate> -c experiments/base/wandb.yaml --config=...`
    from `${env} ${interpreter} -m ${program}` (wandb_agent.Agent._command_run).
    """
    rows = [r for r in rows_of(name, axis) if r.in_sweep]
    parameters: dict[str, dict] = {"config": {"values": [f"experiments/{r.path}" for r in rows]}}
    for key, values in (axis.get("sweep_params") or {}).items():
        parameters[key] = {"values": list(values)}
    sweep = {
        "name": axis["sweep"],
        "project": SWEEP_PROJECT,
        "program": "covis_lightning",
        "method": "grid",
        "metric": {"name": MONITOR, "goal": "maximize"},
        "parameters": parameters,
        "command": [
            "${env}",
            "${interpreter}",
            "-m",
            "${program}",
            axis["subcommand"],
            "-c",
            "experiments/base/wandb.yaml",
            "${args}",
        ],
    }
    return f"sweeps/{axis['sweep']}.yaml", sweep


def sweep_text(name: str, axis: dict, sweep: dict) -> str:
    left_out = [r.path for r in rows_of(name, axis) if not r.in_sweep]
    header = [
        f"# {axis['table']}: one run per row file of axis {name!r} (generated from experiments/axes.yaml).",
        f"# Start: wandb sweep sweeps/{axis['sweep']}.yaml ; then wandb agent ENTITY/{SWEEP_PROJECT}/SWEEP_ID",
    ]
    if left_out:
        header.append(
            f"# Not swept (they need experiments/scale/fsdp.yaml, see docs/reproduce.md): {', '.join(left_out)}"
        )
    return "\n".join(header) + "\n" + yaml.safe_dump(sweep, sort_keys=False, width=200)


@dataclass
class Bank:
    """One generated head-bank file: every value of an axis as a head of one run (model.bank)."""

    axis: str
    coords: dict[str, str]
    path: str  # relative to experiments/
    extends: list[str]
    heads: dict[str, dict[str, object]]  # head name -> its model.* keys (without "model.")
    subcommand: str
    table: str

    def text(self) -> str:
        where = ", ".join(self.coords.values())
        lines = [
            f"# {self.table}, {where}: every row of axis {self.axis!r} as one head bank",
            "# (one frozen backbone pass per batch; metrics val/<head>/..., checkpoints/heads/<head>/best.ckpt,",
            "# bank_summary_*.md in the run folder; docs/architecture.md, model.bank).",
            f"# Generated from experiments/axes.yaml (axis {self.axis}): edit there, then run experiments/generate.py.",
        ]
        here = (EXPERIMENTS / self.path).parent
        lines.append(f"extends: [{', '.join(os.path.relpath(EXPERIMENTS / b, here) for b in self.extends)}]")
        lines += ["model:", "  bank:"]
        for name, keys in self.heads.items():
            inner = ", ".join(f"{k}: {_scalar(v)}" for k, v in keys.items())
            lines.append(f"    {_scalar(name)}: {{{inner}}}")
        return "\n".join(lines) + "\n"

    def command(self) -> str:
        return f"python -m covis_lightning {self.subcommand} -c experiments/{self.path}"


def _head_name(value: object) -> str:
    """A value as a head name (letters, digits, '_', '-'): "1-24" stays, 0.5 -> "w0_5"."""
    text = str(value)
    return text if not isinstance(value, float) else "w" + text.replace(".", "_")


def banks_of(name: str, axis: dict) -> list[Bank]:
    """The bank files of one axis (none when the axis has no `bank` block)."""
    spec = axis.get("bank")
    if not spec:
        return []
    if spec.get("heads_from"):
        key = spec["heads_from"]
        heads = {_head_name(v): {key.split(".", 1)[1]: v} for v in axis["sweep_params"][key]}
    else:
        heads = {}
        for value, entry in axis["values"].items():
            settings = entry.get("set") or {}
            if any(not k.startswith("model.") for k in settings):
                raise SystemExit(f"{AXES_FILE}: axis {name!r} value {value!r} sets non-model keys: no bank head")
            heads[_head_name(value)] = {k.split(".", 1)[1]: v for k, v in settings.items()}
    dims = list(spec["over"])
    out = []
    for combo in itertools.product(*(spec["over"][d] for d in dims)):
        coords = dict(zip(dims, combo))
        out.append(
            Bank(
                axis=name,
                coords=coords,
                path=spec["row"].format(**coords),
                extends=[e.format(**coords) for e in spec["extends"]],
                heads=heads,
                subcommand=axis["subcommand"],
                table=axis["table"],
            )
        )
    return out


def all_banks(axes: dict[str, dict] | None = None) -> list[Bank]:
    axes = load_axes() if axes is None else axes
    return [bank for name, axis in axes.items() for bank in banks_of(name, axis)]


def outputs(axes: dict[str, dict] | None = None) -> dict[Path, str]:
    """Every generated file (absolute path) -> its content."""
    axes = load_axes() if axes is None else axes
    files: dict[Path, str] = {}
    for name, axis in axes.items():
        for row in rows_of(name, axis):
            if EXPERIMENTS / row.path in files:
                raise SystemExit(f"{AXES_FILE}: two rows write {row.path}")
            files[EXPERIMENTS / row.path] = row.text()
        if axis.get("sweep"):
            path, sweep = sweep_of(name, axis)
            files[REPO / path] = sweep_text(name, axis, sweep)
        for bank in banks_of(name, axis):
            if EXPERIMENTS / bank.path in files:
                raise SystemExit(f"{AXES_FILE}: two files write {bank.path}")
            files[EXPERIMENTS / bank.path] = bank.text()
    return files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="list files that differ from axes.yaml; write nothing")
    args = parser.parse_args(argv)
    files = outputs()
    stale = [p for p, text in files.items() if not p.is_file() or p.read_text() != text]
    if args.check:
        for path in stale:
            print(f"out of date with experiments/axes.yaml: {path.relative_to(REPO)}")
        return 1 if stale else 0
    for path in stale:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(files[path])
        print(f"wrote {path.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
