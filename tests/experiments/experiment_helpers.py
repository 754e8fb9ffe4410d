"""Run an experiment config through the real CLI on the tiny synthetic fixture.

The overrides are the ones a user would give to try a paper config on small data: the
dataset roots through the documented environment variables, and on the command line a
tiny backbone preset (24 layers, so every paper layer range is valid), no weights, a small
image size, the fixture's split file and a one-batch smoke run.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import yaml

from covis_lightning.config_files import expand_config_file

REPO = Path(__file__).resolve().parents[2]
EXPERIMENTS = REPO / "experiments"
SWEEPS = REPO / "sweeps"


def load_generator():
    """experiments/generate.py (a repository script, not a package module) as a module."""
    spec = importlib.util.spec_from_file_location("covis_experiments_generate", EXPERIMENTS / "generate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)  # dataclasses look their module up there
    spec.loader.exec_module(sys.modules[spec.name])
    return sys.modules[spec.name]


# Configs that are not LightningCLI runs of a paper row: shared parts, scale-out add-ons
# (composed after a row; tested in tests/reliability), and the SfM experiment's own format.
NOT_ROWS = ("base", "scale", "splits")


def experiment_configs() -> list[Path]:
    return sorted(
        p
        for p in EXPERIMENTS.rglob("*.yaml")
        if not set(p.relative_to(EXPERIMENTS).parts[:-1]) & set(NOT_ROWS)
        and not p.name.startswith("sfm")
        and p.name != "axes.yaml"
    )


def subcommand_for(config: Path) -> str:
    """Zero-shot rows have nothing to fit: they are run with validate, as the docs say."""
    return "validate" if "zero_shot" in config.as_posix() else "fit"


def set_fixture_env(monkeypatch, synthetic_root) -> None:
    monkeypatch.setenv("COVIS_GIBSON_ROOT", str(synthetic_root.gibson_root))
    monkeypatch.setenv("COVIS_HM3D_ROOT", f"{synthetic_root.hm3d_root}/part*")
    monkeypatch.delenv("COVIS_VGGT_WEIGHTS", raising=False)
    monkeypatch.setenv("WANDB_MODE", "disabled")


def smoke_overrides(config: Path, synthetic_root, workdir: Path, cache: Path) -> list[str]:
    args = [
        "--model.backbone=tiny-24",
        "--model.weights=null",
        "--data.image_size=28",
        "--data.batch_size=4",
        f"--data.cache_dir={cache}",
        "--trainer.fast_dev_run=1",
        "--trainer.accelerator=cpu",
        "--trainer.devices=1",
        f"--trainer.default_root_dir={workdir}",
    ]
    if trains_on_gibson(config):  # the real Gibson split file names real scenes: use the fixture's
        args.append(f"--data.split_file={synthetic_root.gibson_split}")
    if composed_data(config).get("test_split_file"):  # a Gibson cross-domain target: the fixture's split
        args.append(f"--data.test_split_file={synthetic_root.gibson_split}")
    return args


def composed_section(config: Path, section: str) -> dict:
    """One top-level section after composing the config's ``extends`` chain (later files win)."""
    out: dict = {}
    for path in expand_config_file(config):
        out.update((yaml.safe_load(Path(path).read_text()) or {}).get(section) or {})
    return out


def composed_data(config: Path) -> dict:
    return composed_section(config, "data")


def trains_on_gibson(config: Path) -> bool:
    expanded = [Path(p) for p in expand_config_file(config)]
    return (EXPERIMENTS / "base" / "gibson.yaml").resolve() in expanded and not any(
        p.name == "hm3d.yaml" for p in expanded[expanded.index((EXPERIMENTS / "base" / "gibson.yaml").resolve()) :]
    )
