"""Fixtures of the reliability suite (helpers live in reliability_helpers.py)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from reliability_helpers import run_dirs, tiny_config, write_yaml

from covis_lightning.cli import main


@pytest.fixture()
def work(tmp_path, monkeypatch) -> Path:
    """A temporary working directory (relative 'runs/' of a CLI run lands here)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One intra-op thread: on a shared 2-core machine two threads contend (3x slower), and a fixed
    thread count keeps CPU float reductions in one order, which exact comparisons rely on."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def trained_run(synthetic_root, tmp_path_factory) -> SimpleNamespace:
    """One tiny pairwise fit (1 epoch, 3 batches) shared by the suite: config, checkpoint, run dir."""
    tmp = tmp_path_factory.mktemp("trained")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = write_yaml(
            tmp / "cfg.yaml",
            tiny_config(synthetic_root, tmp, name="trained", trainer={"max_epochs": 1, "limit_train_batches": 3}),
        )
        main(["fit", "-c", str(cfg)])
    finally:
        torch.set_num_threads(before)
    run = run_dirs(tmp / "runs", "trained")[-1]
    return SimpleNamespace(
        tmp=tmp, cfg=cfg, ckpt=run / "checkpoints" / "last.ckpt", run=run, root=synthetic_root.gibson_root
    )
