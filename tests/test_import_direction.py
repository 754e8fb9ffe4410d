"""Imports flow one way: every module of covis_lightning imports only from units BELOW its own.

A unit is a first-level subpackage (``covis_lightning.data``) or top-level module
(``covis_lightning.io``). Lazy imports (inside functions) count too: they hide a cycle, they do
not remove it. docs/architecture.md draws the same table as a diagram.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "covis_lightning"

# Rank of each unit: a module may import units of a strictly LOWER rank (and its own unit).
RANK = {
    "errors": 0,
    "notices": 0,
    "durations": 0,  # "42 s" / "3.5 min" in progress lines (predict and sfm)
    "io": 1,
    "config_files": 1,  # -c FILE over its extends: bases (the CLI's and sfm's config files)
    "run_folder": 1,  # where a run writes (every logger): run_dir(trainer)
    "checkpoints": 2,  # safe torch.load
    "pairs": 2,  # selection policies + pairs.txt (used by model's predict writer and by sfm)
    "backbone": 3,
    "metrics": 3,
    "data": 4,
    "training": 4,  # fit callbacks (save on signal, resume) and the per-head plateau schedule the model uses
    "identity": 4,  # which experiment a config / checkpoint is (needs backbone presets), --ckpt_path last lookup
    "analysis": 4,  # reads prediction files
    "model": 5,
    "sfm": 5,  # reads prediction files; same rank as model, so neither imports the other
    "checkpoint_merge": 6,  # --ckpt_path: a checkpoint's hparams into the CLI config
    "run_callbacks": 6,  # the callbacks of every CLI run and their option groups
    "cli": 7,
    "__main__": 8,
}


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(path: Path) -> list[tuple[str, int]]:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    package = ".".join(rel.parts[:-1]) if rel.name != "__init__" else ".".join(rel.parts[:-1])
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                found.append((".".join(base + ([node.module] if node.module else [])), node.lineno))
            elif node.module:
                found.append((node.module, node.lineno))
    return [(name, line) for name, line in found if name == "covis_lightning" or name.startswith("covis_lightning.")]


def test_every_unit_has_a_rank():
    units = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    units |= {p.stem for p in PACKAGE.glob("*.py") if p.name != "__init__.py"}
    assert not units - set(RANK), f"give the new unit(s) {sorted(units - set(RANK))} a rank here and in the docs"


def test_imports_point_down():
    upward = []
    for path in sorted(PACKAGE.rglob("*.py")):
        source = _unit("covis_lightning." + ".".join(path.relative_to(PACKAGE).with_suffix("").parts))
        if source in ("", "__init__"):
            continue
        for name, line in _imports(path):
            target = _unit(name)
            if target in ("", source):
                continue
            if RANK[target] >= RANK[source]:
                upward.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {name} ({source} -> {target})")
    assert not upward, "\n".join(upward)
