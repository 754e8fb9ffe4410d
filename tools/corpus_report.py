"""The bad-input corpus table of docs/reliability.md, written from a test run (never by hand).

    nice -n 10 python tools/corpus_report.py                 # run the corpus, rewrite the table
    python tools/corpus_report.py --junit results.xml        # rewrite it from an earlier run's JUnit XML

Runs ``tests/reliability/test_bad_inputs.py`` (every case of its ``CASES``, and the file's other
tests) with pytest's JUnit XML report, then writes between the markers in docs/reliability.md: the
count (cases, how many gave their one message, how many failed, the file's other tests) and one row
per case, its verdict and the first line of the message it printed (``CORPUS | case | message``).
Temporary folders of the run are shortened to ``…/`` so the table reads the same on every machine.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "reliability.md"
CORPUS_FILE = "tests/reliability/test_bad_inputs.py"
CASE_TEST = "test_bad_input_gives_one_clear_message"
MARKERS = "<!-- corpus-table:begin (tools/corpus_report.py) -->", "<!-- corpus-table:end -->"
# pytest's temporary folders (tmp_path, tmp_path_factory) and this checkout, as the docs write paths
TEMP_FOLDER = re.compile(r"/[^\s'\"()]*?/pytest-\d+/[^/\s'\"()]+")


@dataclass
class Case:
    name: str
    verdict: str  # "one message", "FAILED", "error", "skipped"
    message: str


@dataclass
class Run:
    cases: list[Case]
    others: dict[str, int]  # verdict -> count of the file's other tests
    seconds: float


def shorten(text: str) -> str:
    text = TEMP_FOLDER.sub("…", text)
    return text.replace(str(REPO), "…")


def read_junit(path: Path) -> Run:
    """Each corpus case's verdict and printed message, and the other tests' verdicts, from JUnit XML."""
    root = ET.parse(path).getroot()
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    cases: list[Case] = []
    others: dict[str, int] = {}
    seconds = sum(float(s.get("time", 0) or 0) for s in suites)
    for testcase in root.iter("testcase"):
        name = testcase.get("name", "")
        if testcase.find("failure") is not None:
            verdict = "FAILED"
        elif testcase.find("error") is not None:
            verdict = "error"
        elif testcase.find("skipped") is not None:
            verdict = "skipped"
        else:
            verdict = "passed"
        if not name.startswith(CASE_TEST + "["):
            others[verdict] = others.get(verdict, 0) + 1
            continue
        case = name[len(CASE_TEST) + 1 : -1]
        out = "".join(node.text or "" for node in testcase.iter("system-out"))
        printed = [line for line in out.splitlines() if line.startswith(f"CORPUS | {case} | ")]
        message = printed[-1].split(" | ", 2)[2] if printed else ""
        if verdict == "FAILED" and not message:
            failure = testcase.find("failure")
            message = (failure.get("message", "") if failure is not None else "").splitlines()[0:1]
            message = message[0] if message else ""
        cases.append(Case(case, "one message" if verdict == "passed" else verdict, shorten(message)))
    return Run(cases, others, seconds)


def cell(text: str) -> str:
    return text.replace("|", "\\|")


def table(run: Run, stamp: str) -> list[str]:
    good = sum(c.verdict == "one message" for c in run.cases)
    bad = len(run.cases) - good
    others = ", ".join(f"{n} {v}" for v, n in sorted(run.others.items())) or "none"
    lines = [
        f"Corpus from the run of {stamp}: **{len(run.cases)} cases**, {good} with their one clear message, "
        f"{bad} not; the file's other tests: {others}; {run.seconds:.0f} s in all on this machine.",
        "",
        "| case | verdict | message (first line, as printed) |",
        "|---|---|---|",
    ]
    lines += [f"| {cell(c.name)} | {c.verdict} | `{cell(c.message)}` |" for c in run.cases]
    return lines


def replace_block(text: str, lines: list[str]) -> str:
    begin, end = MARKERS
    if begin not in text or end not in text:
        raise SystemExit(f"{DOC}: no {begin} ... {end} markers for the corpus table")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + begin + "\n" + "\n".join(lines) + "\n" + end + tail


def run_corpus(junit: Path, extra: list[str]) -> int:
    command = [sys.executable, "-m", "pytest", CORPUS_FILE, "-q", "-p", "no:cacheprovider"]
    command += [f"--junitxml={junit}", "-o", "junit_logging=system-out", *extra]
    print("+", " ".join(command), flush=True)
    return subprocess.run(command, cwd=REPO).returncode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--junit", type=Path, help="read this JUnit XML (of a run of the corpus) instead of running it")
    parser.add_argument("--doc", type=Path, default=DOC, help="the Markdown file holding the markers")
    args, extra = parser.parse_known_args(argv)
    status = 0
    if args.junit is None:
        with tempfile.TemporaryDirectory() as folder:
            junit = Path(folder) / "corpus.xml"
            status = run_corpus(junit, extra)
            # 0 / 1: every case ran (a failure is a verdict); 2 and up: interrupted or not run, a partial table
            if status > 1 or not junit.is_file():
                print(
                    f"pytest exited {status} (interrupted?) or wrote no report: the table is left as it is",
                    file=sys.stderr,
                )
                return status or 1
            run = read_junit(junit)
    else:
        run = read_junit(args.junit)
    if not run.cases:
        print(f"no {CASE_TEST} cases in the report: the table is left as it is", file=sys.stderr)
        return status or 1
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    lines = table(run, stamp)
    args.doc.write_text(replace_block(args.doc.read_text(), lines))
    print(*lines[:1], sep="\n")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
