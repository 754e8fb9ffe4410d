"""tools/mutation.py: an equivalent mutant is pinned to its diff, so a renumbering by mutmut (the
name then points at another mutant) stops the table instead of counting a real survivor as
equivalent. A tiny fake results folder stands in for a mutmut run."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PREFIX = "covis_lightning.pairs.selection."


def load_tool():
    spec = importlib.util.spec_from_file_location("mutation_tool", REPO / "tools" / "mutation.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (its dataclasses look their module up there)
    spec.loader.exec_module(module)
    return module


# what mutmut 3 writes: the unmutated copy and each mutant as functions of their own
MUTATED = """
def x_grow__mutmut_orig(a):
    b = a + 1
    return b * 2


def x_grow__mutmut_1(a):
    b = a - 1
    return b * 2


def x_grow__mutmut_2(a):
    b = a + 1
    return b / 2


class Box:
    def xǁBoxǁsize__mutmut_orig(self):
        return len(self.items)

    def xǁBoxǁsize__mutmut_1(self):
        return None
"""


def fake_results(root: Path, source: str = MUTATED) -> Path:
    """root/pairs/mutants/covis_lightning/pairs/selection.py(.meta), as tools/mutation.py leaves them."""
    mutated = root / "pairs" / "mutants" / "covis_lightning" / "pairs" / "selection.py"
    mutated.parent.mkdir(parents=True, exist_ok=True)
    mutated.write_text(source, encoding="utf-8")
    names = ["x_grow__mutmut_1", "x_grow__mutmut_2", "xǁBoxǁsize__mutmut_1"]
    codes = {PREFIX + name: 0 for name in names}
    Path(f"{mutated}.meta").write_text(json.dumps({"exit_code_by_key": codes}))
    return root


@pytest.fixture
def tool(tmp_path, monkeypatch):
    tool = load_tool()
    monkeypatch.setattr(tool, "modules", lambda: {"pairs/": {"mutate": ["covis_lightning/pairs/*"], "tests": []}})
    monkeypatch.setattr(tool, "EQUIVALENTS", tmp_path / "equivalents.txt")
    doc = tmp_path / "testing.md"  # never the repository's: a table step that is not refused writes it
    doc.write_text(
        "<!-- mutation-table:before:begin (tools/mutation.py) -->\n<!-- mutation-table:before:end -->\n"
        "<!-- mutation-table:current:begin (tools/mutation.py) -->\n<!-- mutation-table:current:end -->\n"
    )
    monkeypatch.setattr(tool, "DOC", doc)
    return tool


def test_pins_fill_the_unpinned_lines_and_name_the_mutation_not_the_number(tool, tmp_path, capsys):
    results = fake_results(tmp_path / "mutants")
    equivalents = tool.EQUIVALENTS
    equivalents.write_text(
        "# header\n"
        f"{PREFIX}x_grow__mutmut_1 a - 1 for a + 1: the reason\n"
        f"{PREFIX}xǁBoxǁsize__mutmut_1 a method's mutant\n"
        "covis_lightning.metrics.auc.x_f__mutmut_3 no results of metrics/ here: left unpinned\n"
    )
    assert tool.main(["--pin-equivalents", "--results", str(results)]) == 0
    lines = equivalents.read_text().splitlines()
    assert (
        lines[0] == "# header"
        and lines[3] == "covis_lightning.metrics.auc.x_f__mutmut_3 no results of metrics/ here: left unpinned"
    )
    pin = tool.PIN.fullmatch(lines[1].split(" ")[1])
    assert pin and lines[1] == f"{PREFIX}x_grow__mutmut_1 diff={pin.group(1)} a - 1 for a + 1: the reason"
    assert lines[2].startswith(f"{PREFIX}xǁBoxǁsize__mutmut_1 diff=") and lines[2].endswith(" a method's mutant")
    # the old format stays readable: the reason is the same with or without a pin
    assert tool.equivalents(equivalents)[PREFIX + "x_grow__mutmut_1"] == "a - 1 for a + 1: the reason"
    assert "not pinned (no results of their module" in capsys.readouterr().out
    pins = tool.MutantPins(results, tool.modules())
    assert tool.pin_problems(tool.read_equivalents(equivalents), pins, equivalents) == []
    # the pin is the mutation: the same change in another function or another change differ
    assert (
        len({pins.pin(PREFIX + name) for name in ("x_grow__mutmut_1", "x_grow__mutmut_2", "xǁBoxǁsize__mutmut_1")}) == 3
    )
    # lines of the function that the mutant does not change may move or change: the pin holds
    edited = MUTATED.replace("    return b * 2\n", "    c = b * 2  # an edit elsewhere\n    return c\n")
    moved = tool.MutantPins(fake_results(tmp_path / "edited", edited), tool.modules())
    assert moved.pin(PREFIX + "x_grow__mutmut_1") == pins.pin(PREFIX + "x_grow__mutmut_1")
    # nor does indenting the mutated line (a block put around it)
    nested = MUTATED.replace("    b = a + 1\n", "    if a:\n        b = a + 1\n").replace(
        "    b = a - 1\n", "    if a:\n        b = a - 1\n"
    )
    assert nested.count("    if a:\n") == 3
    indented = tool.MutantPins(fake_results(tmp_path / "nested", nested), tool.modules())
    assert indented.pin(PREFIX + "x_grow__mutmut_1") == pins.pin(PREFIX + "x_grow__mutmut_1")


def test_the_table_refuses_an_equivalent_whose_name_now_points_at_another_mutant(tool, tmp_path):
    results = fake_results(tmp_path / "mutants")
    equivalents = tool.EQUIVALENTS
    equivalents.write_text(f"# header\n{PREFIX}x_grow__mutmut_1 a - 1 for a + 1: the reason\n")
    tool.main(["--pin-equivalents", "--results", str(results)])
    pinned = equivalents.read_text().splitlines()[1].split(" ")[1]
    # mutmut renumbered after an edit: _1 is now the b / 2 mutant, the judged one is _2
    swapped = MUTATED.replace("__mutmut_1(a)", "__mutmut_tmp(a)").replace("__mutmut_2(a)", "__mutmut_1(a)")
    fake_results(results, swapped.replace("__mutmut_tmp(a)", "__mutmut_2(a)"))
    with pytest.raises(SystemExit) as refused:
        tool.main(["--table", "--results", str(results)])
    assert str(refused.value) == (
        f"equivalents.txt line 2: {PREFIX}x_grow__mutmut_1 was judged on the mutant with {pinned}, but that "
        f"name is diff={tool.MutantPins(results, tool.modules()).pin(PREFIX + 'x_grow__mutmut_1')} now (mutmut "
        f"renumbers the mutants of a changed function): that diff is {PREFIX}x_grow__mutmut_2 now; "
        "triage the line again (`mutmut show` both)"
    )
    assert "| module |" not in tool.DOC.read_text()  # nothing written
    # --pin-equivalents never rewrites a pin: the line stays wrong until a person triages it
    assert tool.main(["--pin-equivalents", "--results", str(results)]) == 1
    assert equivalents.read_text().splitlines()[1].split(" ")[1] == pinned


def test_the_table_refuses_an_unpinned_line_and_a_mutant_that_is_gone(tool, tmp_path):
    results = fake_results(tmp_path / "mutants")
    equivalents = tool.EQUIVALENTS
    equivalents.write_text(f"{PREFIX}x_grow__mutmut_2 b / 2 for b * 2: the reason\n{PREFIX}x_grow__mutmut_9 gone\n")
    pins = tool.MutantPins(results, tool.modules())
    assert tool.pin_problems(tool.read_equivalents(equivalents), pins, equivalents) == [
        f"equivalents.txt line 1: {PREFIX}x_grow__mutmut_2 is not pinned to its mutant: check it "
        f"(`mutmut show {PREFIX}x_grow__mutmut_2` in {results / 'pairs'}), then run "
        "`python tools/mutation.py --pin-equivalents`",
        f"equivalents.txt line 2: {PREFIX}x_grow__mutmut_9 is no mutant of "
        f"{results / 'pairs/mutants/covis_lightning/pairs/selection.py'} now: triage the line again",
    ]
    with pytest.raises(SystemExit, match="line 1: .* is not pinned to its mutant"):
        tool.write_tables(results)
    assert "| module |" not in tool.DOC.read_text()


def test_a_recorded_first_run_is_kept_even_when_it_stopped_part_way(tool, tmp_path):
    """The "before" table is each module's first run, written once: a later, complete run of the
    module updates "current" only, so the score before the triage stays on record."""
    first = "| `pairs/` | 9 | 2 | 0 | 1 | 0 | 0 | 6 | 0 | 66.7 % (of 3 checked) | - |"
    tool.DOC.write_text(
        f"<!-- mutation-table:before:begin (tools/mutation.py) -->\n{first}\n<!-- mutation-table:before:end -->\n"
        "<!-- mutation-table:current:begin (tools/mutation.py) -->\n<!-- mutation-table:current:end -->\n"
    )
    tool.write_tables(fake_results(tmp_path / "mutants"))
    before, current = tool.recorded_rows("before"), tool.recorded_rows("current")
    assert " | ".join(before["pairs/"]) == first.strip("| ")
    assert current["pairs/"][1:5] == ["3", "0", "0", "3"]  # 3 mutants, 0 killed, 0 timeout, 3 survived


def test_a_changed_file_is_copied_newer_than_an_older_source_mtime_and_an_unchanged_one_untouched(tmp_path):
    """mutmut regenerates a mutated file only when its source is newer: a changed source copied with an
    old mtime (a results folder brought from another checkout) would keep stale mutants."""
    import os
    import time

    tool = load_tool()
    src, dst = tmp_path / "src", tmp_path / "dst"
    src.mkdir()
    (src / "changed.py").write_text("a = 2\n")
    (src / "same.py").write_text("b = 1\n")
    os.utime(src / "changed.py", (1_000_000, 1_000_000))  # an old mtime
    dst.mkdir()
    (dst / "changed.py").write_text("a = 1\n")
    (dst / "same.py").write_text("b = 1\n")
    os.utime(dst / "same.py", (2_000_000, 2_000_000))
    before = time.time() - 1
    tool.sync_tree(src, dst)
    assert (dst / "changed.py").read_text() == "a = 2\n" and (dst / "changed.py").stat().st_mtime >= before
    assert (dst / "same.py").stat().st_mtime == 2_000_000  # unchanged content: not touched
