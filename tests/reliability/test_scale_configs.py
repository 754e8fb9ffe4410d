"""experiments/scale/*.yaml compose after any experiment and say what they claim (DDP, multi-node
under SLURM with auto-requeue, FSDP with per-block wrapping and activation checkpointing).
The 2-rank CPU run of ddp.yaml itself is in test_ddp.py."""

from __future__ import annotations

import pytest
import yaml
from run_helpers import REPO, tiny_config, write_yaml

from covis_lightning.backbone import build_aggregator
from covis_lightning.cli import main

SCALE = REPO / "experiments" / "scale"
EXPERIMENT = REPO / "experiments" / "pairwise_gibson.yaml"


def printed_config(capsys, *files) -> dict:
    args = ["fit"]
    for file in files:
        args += ["-c", str(file)]
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--print_config"])
    assert exit_info.value.code in (0, None)
    return yaml.safe_load(capsys.readouterr().out)


def test_ddp_config_composes_after_an_experiment(capsys):
    config = printed_config(capsys, EXPERIMENT, SCALE / "ddp.yaml")
    trainer = config["trainer"]
    assert trainer["strategy"]["class_path"].endswith("DDPStrategy") and trainer["use_distributed_sampler"]
    assert config["model"]["head"] == "moe" and config["data"]["batch_size"] == 32  # the experiment survives


def test_multinode_config_requeues_under_slurm(capsys):
    trainer = printed_config(capsys, EXPERIMENT, SCALE / "multinode.yaml")["trainer"]
    assert trainer["num_nodes"] == 2
    [plugin] = trainer["plugins"]
    assert plugin["class_path"].endswith("SLURMEnvironment")
    assert plugin["init_args"]["auto_requeue"] is True and plugin["init_args"]["requeue_signal"] == "SIGUSR1"


def test_fsdp_config_wraps_and_checkpoints_every_vggt_block(capsys):
    config = printed_config(
        capsys, REPO / "experiments" / "supplement" / "finetune_multiview_1.2b_moe.yaml", SCALE / "fsdp.yaml"
    )
    strategy = config["trainer"]["strategy"]
    assert strategy["class_path"].endswith("FSDPStrategy")
    assert config["model"]["finetune_blocks"] == "all" and config["model"]["gradient_checkpointing"] is False
    wrap, checkpointed = (
        strategy["init_args"]["auto_wrap_policy"],
        strategy["init_args"]["activation_checkpointing_policy"],
    )
    assert wrap == checkpointed
    # the class paths resolve to the classes the aggregator is built from
    import importlib

    classes = []
    for path in wrap:
        module, name = path.rsplit(".", 1)
        classes.append(getattr(importlib.import_module(module), name))
    aggregator = build_aggregator("tiny")
    blocks = [m for m in aggregator.modules() if isinstance(m, tuple(classes))]
    assert len(blocks) >= 2 * aggregator.depth  # frame + global blocks (and the DINOv2 ones)


def test_fsdp_on_cpu_is_one_clear_error(synthetic_root, tmp_path, capsys):
    """Lightning 2.6's FSDPStrategy needs CUDA: on CPU the user gets one line, not a traceback."""
    cfg = write_yaml(tmp_path / "cfg.yaml", tiny_config(synthetic_root, tmp_path))
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "fit",
                "-c",
                str(cfg),
                "-c",
                str(SCALE / "fsdp.yaml"),
                "--trainer.accelerator=cpu",
                "--trainer.devices=1",
                "--trainer.precision=32-true",
            ]
        )
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fsdp" in err[0].lower() and "GPU" in err[0]
