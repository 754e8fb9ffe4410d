"""tools/corpus_report.py: the corpus table of docs/reliability.md comes from a run's JUnit XML."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def load_tool():
    spec = importlib.util.spec_from_file_location("corpus_report", REPO / "tools" / "corpus_report.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (its dataclasses look their module up there)
    spec.loader.exec_module(module)
    return module


JUNIT = """<?xml version="1.0" encoding="utf-8"?>
<testsuites><testsuite name="pytest" tests="4" time="12.5">
<testcase classname="tests.reliability.test_bad_inputs" name="test_bad_input_gives_one_clear_message[empty val split]">
<system-out>
CORPUS | empty val split | covis_lightning: error: the val set is empty (roots ['/tmp/pytest-of-u/pytest-7/t0/gvgg'])
</system-out></testcase>
<testcase classname="tests.reliability.test_bad_inputs" name="test_bad_input_gives_one_clear_message[a | b]">
<failure message="AssertionError: a | b: 'x' not in: boom&#10;second line">trace</failure></testcase>
<testcase classname="tests.reliability.test_bad_inputs" name="test_consistent_duplicate_rows_are_counted_once"/>
<testcase classname="tests.reliability.test_bad_inputs" name="test_safetensors_named_bin_loads_by_content">
<skipped message="no"/></testcase>
</testsuite></testsuites>
"""


def test_the_table_is_written_from_the_run(tmp_path):
    tool = load_tool()
    junit = tmp_path / "corpus.xml"
    junit.write_text(JUNIT)
    doc = tmp_path / "doc.md"
    begin, end = tool.MARKERS
    doc.write_text(f"# title\n\n{begin}\nold table\n{end}\n\nafter\n")
    assert tool.main(["--junit", str(junit), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith("# title\n\n" + begin + "\n") and text.endswith(end + "\n\nafter\n")
    assert "old table" not in text
    assert "**2 cases**, 1 with their one clear message, 1 not" in text
    assert "the file's other tests: 1 passed, 1 skipped; 12 s" in text
    # the message as printed, the run's temporary folder shortened; a failure shows its first line
    expected = "`covis_lightning: error: the val set is empty (roots ['…/gvgg'])`"
    assert f"| empty val split | one message | {expected} |" in text
    assert "| a \\| b | FAILED | `AssertionError: a \\| b: 'x' not in: boom` |" in text


def test_no_markers_is_an_error_and_the_doc_is_left_alone(tmp_path):
    tool = load_tool()
    junit = tmp_path / "corpus.xml"
    junit.write_text(JUNIT)
    doc = tmp_path / "doc.md"
    doc.write_text("no markers\n")
    with pytest.raises(SystemExit, match="no <!-- corpus-table:begin"):
        tool.main(["--junit", str(junit), "--doc", str(doc)])
    assert doc.read_text() == "no markers\n"


def test_the_docs_hold_the_markers():
    text = (REPO / "docs" / "reliability.md").read_text()
    begin, end = load_tool().MARKERS
    assert text.count(begin) == 1 and text.count(end) == 1 and text.index(begin) < text.index(end)


def test_an_interrupted_run_leaves_the_table_alone(tmp_path, monkeypatch):
    tool = load_tool()
    doc = tmp_path / "doc.md"
    begin, end = tool.MARKERS
    doc.write_text(f"{begin}\nold table\n{end}\n")

    def interrupted(junit, extra):  # pytest stopped by Ctrl-C writes the cases it had run
        junit.write_text(JUNIT)
        return 2

    monkeypatch.setattr(tool, "run_corpus", interrupted)
    assert tool.main(["--doc", str(doc)]) == 2
    assert "old table" in doc.read_text()
