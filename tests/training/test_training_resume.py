"""training/resume.py: the W&B run id a resumed fit continues (the offline run that continues it is in
tests/reliability/test_wandb_resume.py)."""

from __future__ import annotations

from covis_lightning.training.resume import WANDB_ID_FILE, continue_wandb_run


def test_explicit_wandb_id_in_the_config_wins(tmp_path):
    (tmp_path / WANDB_ID_FILE).write_text("stored\n")
    config = {
        "trainer": {
            "logger": {
                "class_path": "lightning.pytorch.loggers.WandbLogger",
                "init_args": {"project": "p", "id": "mine"},
            }
        }
    }
    assert continue_wandb_run(config, tmp_path / "last.ckpt") is None
    assert config["trainer"]["logger"]["init_args"]["id"] == "mine"
