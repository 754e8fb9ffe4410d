"""Every W&B sweep is valid and runs as `wandb agent` runs it.

The command line is built by wandb's own agent code (``wandb_agent.Agent._command_run``, with
the process launch replaced by a recorder), so ``${env}``, ``${interpreter}``, ``${program}``
and ``${args}`` expand exactly as they will for a user; then that command runs in-process
(fast_dev_run, WANDB_MODE=disabled) on the tiny fixture.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import yaml
from experiment_helpers import EXPERIMENTS, REPO, SWEEPS, load_generator, set_fixture_env, smoke_overrides
from wandb import wandb_agent

from covis_lightning.cli import main

SWEEP_FILES = sorted(SWEEPS.glob("*.yaml"))
GENERATE = load_generator()


def load(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


def grid_points(sweep: dict) -> list[dict]:
    params = sweep["parameters"]
    keys = list(params)
    return [dict(zip(keys, values)) for values in itertools.product(*(params[k]["values"] for k in keys))]


def agent_command(sweep: dict, point: dict, monkeypatch, tmp_path) -> list[str]:
    """The argv wandb's agent would launch for this sweep and grid point (nothing is started)."""
    launched: list[list[str]] = []

    class Recorder:
        def __init__(self, command=None, **_):
            launched.append(list(command))

    monkeypatch.setattr(wandb_agent, "AgentProcess", Recorder)
    for name in ("WANDB_DIR", "WANDB_RUN_ID", "WANDB_SWEEP_ID", "WANDB_SWEEP_PARAM_PATH"):
        monkeypatch.setenv(name, str(tmp_path) if name == "WANDB_DIR" else "offline-test")
    agent = wandb_agent.Agent(api=None, queue=None, sweep_id="offline-test")
    agent._sweep_command = list(sweep["command"])
    # what the sweep server sends for a run: the sweep's program and one value per parameter
    agent._command_run(
        {"run_id": "run0", "program": sweep["program"], "args": {k: {"value": v} for k, v in point.items()}}
    )
    assert len(launched) == 1
    return launched[0]


@pytest.mark.parametrize("path", SWEEP_FILES, ids=[p.stem for p in SWEEP_FILES])
def test_sweep_file_is_valid(path):
    sweep = load(path)
    assert sweep["method"] == "grid"
    assert sweep["project"] == "co-vggt" and sweep["program"] == "covis_lightning"
    assert sweep["metric"] == {"name": "val/auc_per_graph", "goal": "maximize"}
    assert sweep["command"][:4] == ["${env}", "${interpreter}", "-m", "${program}"]
    assert sweep["command"][-1] == "${args}"
    assert sweep["command"][4] in ("fit", "validate")
    for config in sweep["parameters"]["config"]["values"]:
        assert (REPO / config).is_file(), config


def test_agent_builds_the_documented_command(tmp_path, monkeypatch):
    sweep = load(SWEEPS / "regression_weight.yaml")
    point = {"config": "experiments/supplement/regression_pairwise.yaml", "model.regression_weight": 0.5}
    assert agent_command(sweep, point, monkeypatch, tmp_path) == [
        "/usr/bin/env",
        "python",
        "-m",
        "covis_lightning",
        "fit",
        "-c",
        "experiments/base/wandb.yaml",
        "--config=experiments/supplement/regression_pairwise.yaml",
        "--model.regression_weight=0.5",
    ]


@pytest.mark.parametrize("path", SWEEP_FILES, ids=[p.stem for p in SWEEP_FILES])
def test_agent_command_runs(path, synthetic_root, tmp_path, monkeypatch, index_cache):
    """The last grid point of each sweep, launched as the agent builds it, from a checkout root."""
    sweep = load(path)
    point = grid_points(sweep)[-1]
    command = agent_command(sweep, point, monkeypatch, tmp_path / "wandb")
    assert command[:4] == ["/usr/bin/env", "python", "-m", "covis_lightning"], command
    work = tmp_path / "checkout"
    work.mkdir()
    (work / "experiments").symlink_to(EXPERIMENTS)  # the agent runs in the repository root
    monkeypatch.chdir(work)
    set_fixture_env(monkeypatch, synthetic_root)
    row = REPO / point["config"]
    cli = main(command[4:] + smoke_overrides(row, synthetic_root, tmp_path, index_cache))
    assert "val/auc_per_graph" in cli.trainer.callback_metrics
    logger = cli.config[command[4]]["trainer"]["logger"]
    assert logger["class_path"].endswith("WandbLogger") and logger["init_args"]["project"] == "co-vggt"
    assert logger["init_args"]["name"] is None  # W&B names the sweep run; no leftover CSV-logger name
    for key, value in point.items():
        if key != "config":
            group, field = key.split(".", 1)
            assert str({"model": cli.model, "data": cli.datamodule}[group].hparams[field]) == str(value)


def test_sweeps_are_exactly_the_generated_ones():
    """No hand-written sweep beside the axes: each file is one axis's grid over its row files."""
    axes = GENERATE.load_axes()
    generated = {REPO / GENERATE.sweep_of(name, axis)[0] for name, axis in axes.items() if axis.get("sweep")}
    assert set(SWEEP_FILES) == generated


def test_aggregator_sweep_matches_the_aggregator_rows():
    """5 pair aggregators x 2 datasets, as paper Table 5 and the row files: not features x heads."""
    rows = sorted(p.relative_to(REPO).as_posix() for p in (EXPERIMENTS / "ablation" / "aggregator").glob("*.yaml"))
    swept = sorted(load(SWEEPS / "aggregators.yaml")["parameters"]["config"]["values"])
    assert swept == rows and len(rows) == 10


@pytest.mark.parametrize("name", ["layers", "zero_shot_layers", "aggregators", "cross_domain"])
def test_sweeps_cover_both_datasets_or_modes_where_the_paper_does(name):
    values = load(SWEEPS / f"{name}.yaml")["parameters"]["config"]["values"]
    text = " ".join(values)
    if name == "layers":  # Table 6 left: Gibson, both modes
        assert "pairwise_" in text and "multiview_" in text
    else:
        assert "gibson" in text and "hm3d" in text


def test_the_sweep_metric_is_the_checkpoint_monitor_from_its_one_definition():
    from covis_lightning.metrics.collection import MONITOR

    assert GENERATE.MONITOR == MONITOR
