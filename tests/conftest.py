"""Shared test fixtures (used by several test folders; a folder's own ones live in its conftest.py).

`synthetic_root` builds ONE tiny synthetic Co-VisiON dataset per test session (a few
seconds) in the real on-disk layout; tests must treat it as read-only (copy it when a
test needs to modify files). `trained_run` is one tiny fit on it, shared by every test
that only needs a trained checkpoint.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

# One intra-op thread per test process (and per spawned DDP rank / CLI subprocess, which
# inherit the variable). The test models are tiny: with 2 OpenMP threads on a shared 2-core
# machine every small op waits for a descheduled thread (measured: a tiny-24 forward takes
# 2.7 s with 2 threads under load vs 0.018 s with 1), and DDP ranks oversubscribe the cores.
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

from covis_lightning.data.synthetic import SyntheticConfig, SyntheticDataset, generate_dataset  # noqa: E402

SYNTHETIC_TEST_CONFIG = SyntheticConfig(
    seed=2026,
    gibson_scenes=6,
    gibson_versions=2,
    hm3d_scenes=4,
    hm3d_parts=2,
    max_floors=2,
    min_views=4,
    max_views=7,
    width=48,
    height=48,
)


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory) -> SyntheticDataset:
    """A tiny synthetic dataset, generated once per session. Read-only.

    Returns `covis_lightning.data.synthetic.SyntheticDataset` with:

    - ``out``: the folder holding everything;
    - ``gibson_root``: ``out/gvgg`` (Gibson layout ``temp/More_vis/Synth00k-{1,2}/{floor}/saved_obs``;
      6 base scenes x 2 versions x 1-2 floors, 4-7 views of 48x48 px);
    - ``hm3d_root``: ``out/hvgg`` with parts ``parta``, ``partb`` (pass ``f"{hm3d_root}/part*"``
      as a root; 4 scenes ``{id}.basis``, 1-2 floors);
    - ``gibson_split`` / ``hm3d_split``: split JSONs in the real schema (0.8 / 0.9, seed 2026);
    - ``fractions`` / ``labels``: dicts graph name ("Synth000-1/0") -> exact co-visible
      fractions [P, 2] and labels [P], pairs in row-major i<j order.

    Use with e.g. ``CoVisionDataModule(train_roots=[str(synthetic_root.gibson_root)],
    split_file=str(synthetic_root.gibson_split), image_size=28, cache_dir=str(tmp_path))``.
    """
    return generate_dataset(tmp_path_factory.mktemp("synthetic"), SYNTHETIC_TEST_CONFIG)


@pytest.fixture(scope="session")
def index_cache(tmp_path_factory) -> Path:
    """One dataset-index cache folder for the session (CLI and experiment-config runs): the
    read-only fixture roots are indexed once."""
    return tmp_path_factory.mktemp("index_cache")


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
    from run_helpers import run_dirs, tiny_config, write_yaml

    from covis_lightning.cli import main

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
