"""Every W&B sweep file is valid, every grid point is accepted by the CLI, and one expanded
command per sweep really runs (fast_dev_run, WANDB_MODE=disabled) on the tiny fixture."""

from __future__ import annotations

import itertools
import random
from pathlib import Path

import pytest
import yaml
from experiment_runner import REPO, SWEEPS, set_fixture_env, smoke_overrides

from covis_lightning.cli import build_cli, main

SWEEP_FILES = sorted(SWEEPS.glob("*.yaml"))
AXES = {  # every ablation axis of the paper has a sweep
    "layers_pairwise",
    "layers_multiview",
    "zero_shot_layers_pairwise",
    "zero_shot_layers_multiview",
    "aggregators",
    "cross_domain",
    "finetune_sizes",
    "regression_weight",
}


def load(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


def grid_points(sweep: dict, sample: int = 5, seed: int = 0) -> list[dict]:
    params = sweep["parameters"]
    keys = sorted(params)
    if sweep["method"] == "grid":
        return [dict(zip(keys, values)) for values in itertools.product(*(params[k]["values"] for k in keys))]
    rng = random.Random(seed)  # random / bayes: a sample of the space
    return [{k: rng.choice(params[k]["values"]) for k in keys} for _ in range(sample)]


def expand_command(sweep: dict, point: dict) -> list[str]:
    """W&B's expansion: ${env} / ${interpreter} drop out here, ${args} -> --key=value."""
    out = []
    for token in sweep["command"]:
        if token == "${args}":
            out += [f"--{k}={v}" for k, v in point.items()]
        elif token not in ("${env}",):
            out.append(token)
    return out


def cli_args(command: list[str]) -> list[str]:
    """The arguments after ``python -m covis_lightning``, with repo-relative config paths."""
    assert command[:3] == ["python", "-m", "covis_lightning"], command
    args = command[3:]
    return [
        str(REPO / a)
        if a.startswith("experiments/")
        else (f"--config={REPO / a.split('=', 1)[1]}" if a.startswith("--config=experiments/") else a)
        for a in args
    ]


def effective_config(sweep: dict, point: dict) -> Path:
    """The experiment whose data the run trains on: a swept ``config`` is composed last."""
    if "config" in point:
        return REPO / point["config"]
    return REPO / sweep["command"][sweep["command"].index("-c") + 1]


def test_every_axis_has_a_sweep():
    assert AXES <= {p.stem for p in SWEEP_FILES}


@pytest.mark.parametrize("path", SWEEP_FILES, ids=[p.stem for p in SWEEP_FILES])
def test_sweep_file_is_valid(path):
    sweep = load(path)
    assert sweep["method"] in ("grid", "random", "bayes")
    assert sweep["metric"] == {"name": "val/auc_per_graph", "goal": "maximize"}
    assert sweep["command"][-1] == "${args}"
    command = sweep["command"]
    sub = command.index("covis_lightning") + 1
    assert command[sub] in ("fit", "validate") and command[sub + 1] == "-c"
    assert (REPO / command[sub + 2]).is_file(), command[sub + 2]
    for key, spec in sweep["parameters"].items():
        assert key == "config" or key.split(".")[0] in ("model", "data", "trainer"), key
        assert spec["values"], key
        if key.endswith("layers"):  # scalar strings ("14-24"), never lists
            assert all(isinstance(v, str) for v in spec["values"]), spec["values"]


@pytest.mark.parametrize("path", SWEEP_FILES, ids=[p.stem for p in SWEEP_FILES])
def test_every_point_is_accepted_by_the_cli(path, synthetic_root, tmp_path, monkeypatch, index_cache):
    """Parse + instantiate (no training) each grid point with the smoke overrides."""
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    sweep = load(path)
    for point in grid_points(sweep):
        base = effective_config(sweep, point)
        args = cli_args(expand_command(sweep, point))[1:]  # run=False parses without a subcommand
        cli = build_cli(args + smoke_overrides(base, synthetic_root, tmp_path, index_cache), run=False)
        for key, value in point.items():
            if key == "config":
                continue
            group, field = key.split(".", 1)
            hparams = {"model": cli.model, "data": cli.datamodule}[group].hparams
            assert str(hparams[field]) == str(value), (key, value)


@pytest.mark.parametrize("path", SWEEP_FILES, ids=[p.stem for p in SWEEP_FILES])
def test_one_expanded_command_runs(path, synthetic_root, tmp_path, monkeypatch, index_cache):
    monkeypatch.chdir(tmp_path)
    set_fixture_env(monkeypatch, synthetic_root)
    sweep = load(path)
    point = grid_points(sweep)[-1]
    base = effective_config(sweep, point)
    cli = main(cli_args(expand_command(sweep, point)) + smoke_overrides(base, synthetic_root, tmp_path, index_cache))
    assert "val/auc_per_graph" in cli.trainer.callback_metrics
