"""Exact resume with DataLoader workers: a fit stopped mid-epoch (or at an epoch boundary) and resumed
with ``--ckpt_path last`` ends with exactly the weights and metrics of an uninterrupted run, with 0 and 2
workers and persistent workers. (With workers the loader fetches its first indices as soon as its
iterator exists, before any callback hook: the skip must be in the loader's restored state.)

The interruption is ``--trainer.max_steps``: 7 steps per epoch, 14 in all; a stop at step 10 is epoch 1
after 3 of 7 batches, a stop at step 7 is the epoch boundary. It also checks that a max_steps stop
writes a checkpoint that resumes mid-epoch.
"""

from __future__ import annotations

import warnings

import pytest
import torch
from run_helpers import (
    assert_same_tensors,
    final_val_metrics,
    run_dirs,
    tiny_config,
    trained_tensors,
    write_yaml,
)

from covis_lightning.cli import main

_STRAIGHT: dict = {}


def _fit(cfg, name: str, *extra: str):
    main(["fit", "-c", str(cfg), f"--trainer.logger.init_args.name={name}", *extra])
    return run_dirs(cfg.parent / "runs", name)[-1]


def _straight(synthetic_root, tmp_path_factory, workers: int, persistent: bool):
    key = (workers, persistent)
    if key not in _STRAIGHT:
        tmp = tmp_path_factory.mktemp(f"straight{workers}{int(persistent)}")
        cfg = write_yaml(tmp / "cfg.yaml", _config(synthetic_root, tmp, workers, persistent))
        _STRAIGHT[key] = _fit(cfg, "straight")
    return _STRAIGHT[key]


def _config(synthetic_root, tmp, workers: int, persistent: bool) -> dict:
    return tiny_config(synthetic_root, tmp, data={"num_workers": workers, "persistent_workers": persistent})


@pytest.mark.parametrize(
    ("workers", "persistent", "stop"),
    [(0, False, 10), (2, False, 10), (2, True, 10), (2, False, 7)],
    ids=["0-workers-mid-epoch", "2-workers-mid-epoch", "2-persistent-workers-mid-epoch", "2-workers-epoch-boundary"],
)
def test_resume_equals_uninterrupted(synthetic_root, tmp_path, tmp_path_factory, work, workers, persistent, stop):
    straight = _straight(synthetic_root, tmp_path_factory, workers, persistent)
    cfg = write_yaml(tmp_path / "cfg.yaml", _config(synthetic_root, tmp_path, workers, persistent))
    first = _fit(cfg, "resume", f"--trainer.max_steps={stop}")
    saved = torch.load(first / "checkpoints" / "last.ckpt", weights_only=True)
    assert saved["global_step"] == stop
    position = saved["loops"]["fit_loop"]["state_dict"]["combined_loader"][0]
    assert position == {"batches_done": stop % 7 or 7, "batches_per_epoch": 7}

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        resumed = _fit(cfg, "resume", "--ckpt_path", "last")
    assert not [w for w in caught if "not resumable" in str(w.message)]  # the loader is resumable: no false alarm
    assert resumed == first and run_dirs(tmp_path / "runs", "resume") == [first]  # the run folder goes on
    ckpt = torch.load(resumed / "checkpoints" / "last.ckpt", weights_only=True)
    assert ckpt["global_step"] == 14 and ckpt["epoch"] == 1
    want = final_val_metrics(straight)
    assert want and final_val_metrics(resumed) == want
    assert_same_tensors(
        trained_tensors(resumed / "checkpoints" / "last.ckpt"), trained_tensors(straight / "checkpoints" / "last.ckpt")
    )
    auc = round(final_val_metrics(resumed)["val/auc_per_graph"], 4)
    print(f"\nRESUME | workers={workers} persistent={persistent} stop=step {stop} | weights equal, auc {auc}")
