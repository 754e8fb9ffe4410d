"""docs/architecture.md (and README.md) stay true to the package's files and import ranks.

A doc naming a removed or renamed module, a new module the architecture page does not name, or a
diagram rank that differs from ``test_import_direction.RANK`` fails here.
"""

from __future__ import annotations

import re
from pathlib import Path

from test_import_direction import RANK

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "covis_lightning"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
SUBPACKAGES = sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file())


def named_paths(text: str) -> set[str]:
    """Package paths a text names, relative to covis_lightning/: ``covis_lightning/io.py`` and
    the short ``model/bank.py`` form (a subpackage first; ``tests/model/...`` is not one)."""
    full = re.findall(r"covis_lightning/([\w/]+\.py)", text)
    subpackage = "|".join(SUBPACKAGES)
    short = re.findall(rf"(?<![\w/.])((?:{subpackage})/[\w/]+\.py)", text)
    return set(full) | set(short)


def test_named_paths_finds_both_forms():
    text = "see covis_lightning/io.py, `model/bank.py` and tests/model/test_bank.py"
    assert named_paths(text) == {"io.py", "model/bank.py"}


def test_every_module_a_doc_names_exists():
    missing = [
        f"{doc.relative_to(ROOT)} names covis_lightning/{path}"
        for doc in (ARCHITECTURE, ROOT / "README.md")
        for path in sorted(named_paths(doc.read_text(encoding="utf-8")))
        if not (PACKAGE / path).is_file()
    ]
    assert not missing, "\n".join(missing)


def _modules_section() -> str:
    text = ARCHITECTURE.read_text(encoding="utf-8")
    start = text.index("\n## Modules\n")
    return text[start : text.index("\n## ", start + 1)]


def test_every_module_is_named_on_the_architecture_page():
    """Each subpackage's bullet (``- `model/`: ...``) names each of its modules; the other
    bullets name the top-level ones."""
    section = _modules_section()
    bullets = re.split(r"\n- ", section)
    by_package = {m.group(1): b for b in bullets if (m := re.match(r"`(\w+)/`:", b))}
    others = "\n".join(b for b in bullets if not re.match(r"`\w+/`:", b))
    unnamed = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        if rel.name == "__init__.py":
            continue
        where = by_package.get(rel.parts[0], "") if len(rel.parts) > 1 else others
        if f"`{rel.name}`" not in where:
            unnamed.append(str(rel))
    assert not unnamed, f"name these modules (one line each) in docs/architecture.md's Modules section: {unnamed}"


def test_diagram_ranks_match_the_import_test():
    diagram = {}
    for line in ARCHITECTURE.read_text(encoding="utf-8").splitlines():
        if match := re.match(r"\s+rank (\d+)\s+(.*)", line):
            for word in match.group(2).split():
                if word in RANK:
                    diagram[word] = int(match.group(1))
    assert diagram == RANK
