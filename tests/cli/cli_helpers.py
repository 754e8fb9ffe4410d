"""Helpers of the CLI tests: a small complete config for the synthetic fixture and the tiny backbone."""

from __future__ import annotations

from pathlib import Path

import yaml


def write_config(path: Path, root, tmp: Path, mode: str = "pairwise", cache: Path | None = None, **model) -> Path:
    """A complete small config for the synthetic fixture and the tiny backbone.

    ``cache``: the index cache folder (pass the session ``index_cache`` so the fixture roots
    are indexed once per session); default ``tmp / "cache"``.
    """
    config = {
        "trainer": {
            "accelerator": "cpu",
            "devices": 1,
            "max_epochs": 1,
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "num_sanity_val_steps": 0,  # the tests check real validation epochs only
            "log_every_n_steps": 1,
            "logger": {
                "class_path": "lightning.pytorch.loggers.CSVLogger",
                "init_args": {"save_dir": str(tmp / "runs"), "name": "t"},
            },
        },
        "model": {
            "backbone": "tiny",
            "layers": "all",
            "proj_dim": 32,
            "num_queries": 2,
            "summary_heads": 2,
            "gradient_checkpointing": False,
            **model,
        },
        "data": {
            "mode": mode,
            "train_roots": [str(root.gibson_root)],
            "split_file": str(root.gibson_split),
            "image_size": 28,
            "batch_size": 8,
            "cache_dir": str(cache or tmp / "cache"),
        },
    }
    path.write_text(yaml.safe_dump(config))
    return path
