"""The repository stands alone: no tracked source, config or script names a path of the workplace it was
written in (its shared spec folder), so a clone anywhere — the GitHub workflow included — runs the same."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Built from pieces so that this file does not match itself. An absolute path starts a token
# (after a space, quote, bracket or "="); a relative folder such as OUT/work is not one.
FORBIDDEN = re.compile(r"(?:^|[\s\"'(=\[])(/" + "work/|\\.\\./" + "shared/)", re.MULTILINE)


def test_no_tracked_file_reads_outside_the_checkout():
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    offenders = []
    for name in files:
        path = REPO / name
        if path.suffix not in {".py", ".yaml", ".yml", ".toml", ".cfg", ".sh", ""} or not path.is_file():
            continue
        text = path.read_text(errors="replace")
        offenders += [f"{name}: {hit.group(1)}" for hit in FORBIDDEN.finditer(text)]
    assert not offenders, offenders


def test_fixtures_readme_lists_every_fixture():
    fixtures = REPO / "tests" / "fixtures"
    readme = (fixtures / "README.md").read_text()
    files = [p.relative_to(fixtures).as_posix() for p in fixtures.rglob("*") if p.is_file() and p.name != "README.md"]
    assert files and all(f"`{f}`" in readme for f in files), files
