"""Mutation testing of the core modules with mutmut, one module at a time; writes the score table.

    nice -n 10 python tools/mutation.py                    # every core module (hours on a loaded 2-core host)
    nice -n 10 python tools/mutation.py metrics/ pairs/    # some of them
    python tools/mutation.py --table                       # only rewrite the tables from the last results
    python tools/mutation.py --pin-equivalents             # pin new lines of mutation_equivalents.txt

Each module of ``[tool.covis_mutation.modules]`` (pyproject.toml) runs in its own work copy,
``mutants/<module>/`` (covis_lightning/, tests/ and a pyproject.toml whose ``[tool.mutmut]`` mutates
that module only and selects its tests), so mutmut's test-to-function map is built from that
module's tests alone and each mutant runs only the tests that reach the mutated function
(mutmut 3's per-test selection). A rerun re-syncs the copy and keeps mutmut's results for what did
not change, so after adding tests only the affected mutants run again.

The two tables between the markers in docs/testing.md are generated here, "before" (each module's
first run) and "current": killed, survived, no test reaching the code, timeouts, equivalent mutants
(listed with a reason in tools/mutation_equivalents.txt) and the score,
(killed + timeout) / (mutants - equivalent). mutants/ is git-ignored, so a module not run in this
checkout keeps its rows from docs/testing.md (a module's first run is recorded once, in "before").

Each equivalent is pinned (``diff=PIN``) to the diff of the mutant it was judged on: mutmut
renumbers a function's mutants when the function changes, and the table step refuses a name whose
mutant no longer has that diff rather than count a real survivor as equivalent.
"""

from __future__ import annotations

import argparse
import ast
import difflib
import filecmp
import fnmatch
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pytest brings tomli (the same API) on Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "mutants"
DOC = REPO / "docs" / "testing.md"
EQUIVALENTS = REPO / "tools" / "mutation_equivalents.txt"
MARKERS = "<!-- mutation-table:{block}:begin (tools/mutation.py) -->", "<!-- mutation-table:{block}:end -->"
# mutmut's exit-code verdicts (mutmut.stats.status_by_exit_code), folded into the table's columns
VERDICT = {1: "killed", 3: "killed", 37: "killed", 0: "survived", 5: "no tests", 33: "no tests", 34: "skipped"}
TIMEOUT_CODES = {36, -24, 24, 152, 255}
PIN = re.compile(r"diff=([0-9a-f]{12})")  # an equivalent's pin to its mutant (pin_of)


def modules() -> dict[str, dict]:
    with open(REPO / "pyproject.toml", "rb") as handle:
        return tomllib.load(handle)["tool"]["covis_mutation"]["modules"]


def slug(module: str) -> str:
    return module.strip("/").replace("/", "_").replace(".py", "")


def sync_tree(src: Path, dst: Path) -> None:
    """Make ``dst`` a copy of ``src``: files whose content is unchanged are not touched, so mutmut sees
    only real changes; a changed file is written now (not with the source's mtime), so that it is newer
    than mutmut's mutated copy of it even when that copy came from another checkout's later run."""
    dst.mkdir(parents=True, exist_ok=True)
    names = {p.name for p in src.iterdir() if p.name != "__pycache__"}
    for old in dst.iterdir():
        if old.name not in names and old.name != "__pycache__":
            shutil.rmtree(old) if old.is_dir() else old.unlink()
    for name in sorted(names):
        s, d = src / name, dst / name
        if s.is_dir():
            sync_tree(s, d)
        elif not d.is_file() or not filecmp.cmp(s, d, shallow=False):
            shutil.copyfile(s, d)


def module_pyproject(spec: dict) -> str:
    """The repository's pyproject.toml with [tool.mutmut] narrowed to one module and its tests."""
    text = (REPO / "pyproject.toml").read_text()
    start = text.index("[tool.mutmut]")
    end = text.index("\n[", start + 1)
    section = text[start:end]

    def replace_list(section: str, key: str, values: list[str]) -> str:
        pattern = re.compile(rf"^{key} = \[.*?\]\n", re.MULTILINE | re.DOTALL)
        assert pattern.search(section), key
        return pattern.sub(lambda _: f"{key} = {json.dumps(values)}\n", section, count=1)

    section = replace_list(section, "only_mutate", spec["mutate"])
    section = replace_list(section, "pytest_add_cli_args_test_selection", spec["tests"])
    return text[:start] + section + text[end:]


def prepare(module: str, spec: dict) -> Path:
    work = WORK / slug(module)
    # experiments: configs and splits tests read; docs: pages tests check against the code (metrics)
    for name in ("covis_lightning", "tests", "experiments", "docs"):
        sync_tree(REPO / name, work / name)
    pyproject = module_pyproject(spec)
    target = work / "pyproject.toml"
    if not target.is_file() or target.read_text() != pyproject:
        target.write_text(pyproject)
    return work


def run_module(module: str, spec: dict) -> float:
    work = prepare(module, spec)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # import the mutated copy only
    start = time.monotonic()
    print(f"== {module}: mutmut run in {work.relative_to(REPO)}", flush=True)
    with open(work / "mutmut-run.log", "w") as log:
        done = subprocess.run(
            [sys.executable, "-m", "mutmut", "run", "--max-children", str(min(2, os.cpu_count() or 1))],
            cwd=work,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    seconds = time.monotonic() - start
    (work / "wall_seconds").write_text(f"{seconds:.0f}\n")
    print(f"   exit {done.returncode} after {seconds / 60:.1f} min (log: {work / 'mutmut-run.log'})", flush=True)
    return seconds


@dataclass
class Equivalent:
    """One line of tools/mutation_equivalents.txt: ``mutant_name [diff=PIN] reason``."""

    lineno: int
    name: str
    pin: str | None  # pin_of() of the mutant it was judged on; None on a line not pinned yet
    reason: str


def read_equivalents(path: Path | None = None) -> list[Equivalent]:
    path = path or EQUIVALENTS
    found = []
    if path.is_file():
        for lineno, line in enumerate(path.read_text().splitlines(), start=1):
            if line.strip() and not line.startswith("#"):
                name, _, rest = line.partition(" ")
                first, _, after = rest.strip().partition(" ")
                pin = PIN.fullmatch(first)
                reason = after.strip() if pin else rest.strip()
                if not reason:
                    sys.exit(f"{path} line {lineno}: {name} has no reason")
                found.append(Equivalent(lineno, name, pin.group(1) if pin else None, reason))
    return found


def equivalents(path: Path | None = None) -> dict[str, str]:
    """mutant name -> why it cannot be told apart from the original."""
    return {line.name: line.reason for line in read_equivalents(path)}


def mutated_file(name: str) -> str:
    """covis_lightning.sfm.colmap.x_f__mutmut_3 -> covis_lightning/sfm/colmap.py (a method's
    mangled name, xǁClassǁmethod__mutmut_3, holds no dot)."""
    return name.rpartition(".")[0].replace(".", "/") + ".py"


def function_sources(source: str) -> dict[str, str]:
    """name -> source of every function and method of a mutated file (mutmut writes each mutant,
    and the unmutated copy ``<mangled>__mutmut_orig``, as a function of its own)."""
    lines = source.splitlines()
    found = {}
    for node in ast.parse(source).body:
        for item in [node, *(node.body if isinstance(node, ast.ClassDef) else [])]:
            if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                found[item.name] = "\n".join(lines[item.lineno - 1 : item.end_lineno])
    return found


def pin_of(functions: dict[str, str], name: str) -> str | None:
    """12 hex digits of the SHA-256 of what a mutant changes: its function's name and the lines
    that differ from the unmutated copy (indentation stripped), so a pin survives edits of other
    lines and breaks when the number names another mutation. None when there is no such mutant."""
    mangled = name.rpartition(".")[2]
    base = re.sub(r"__mutmut_\d+$", "", mangled)
    mutant, original = functions.get(mangled), functions.get(base + "__mutmut_orig")
    if mutant is None or original is None:
        return None
    mutant = mutant.replace(mangled, base)
    original = original.replace(base + "__mutmut_orig", base)
    changed = [
        line[0] + line[1:].strip()
        for line in difflib.unified_diff(original.splitlines(), mutant.splitlines(), n=0, lineterm="")
        if line[:1] in "+-" and not line.startswith(("+++", "---"))
    ]
    return hashlib.sha256("\n".join([base, *changed]).encode()).hexdigest()[:12]


class MutantPins:
    """The pins of the mutants in one results folder (``mutants/`` of a checkout: one work copy
    per module, as run_module leaves them), read lazily, one mutated file at a time."""

    def __init__(self, root: Path, known: dict[str, dict]) -> None:
        self.root, self.known = root, known
        self._functions: dict[Path, dict[str, str]] = {}

    def module_of(self, name: str) -> str | None:
        path = mutated_file(name)
        for module, spec in self.known.items():
            if any(fnmatch.fnmatch(path, pattern) for pattern in spec["mutate"]):
                return module
        return None

    def mutated_path(self, name: str) -> Path | None:
        """The module's mutated copy of the file, None when that module has no results here."""
        module = self.module_of(name)
        if module is None:
            return None
        path = self.root / slug(module) / "mutants" / mutated_file(name)
        return path if Path(f"{path}.meta").is_file() else None

    def pin(self, name: str) -> str | None:
        path = self.mutated_path(name)
        assert path is not None
        if path not in self._functions:
            self._functions[path] = function_sources(path.read_text(encoding="utf-8"))
        return pin_of(self._functions[path], name)

    def named(self, path: Path, pin: str) -> list[str]:
        """The mutants of that file whose pin is ``pin`` (where a renumbered one went)."""
        codes = json.loads(Path(f"{path}.meta").read_text())["exit_code_by_key"]
        return sorted(name for name in codes if self.pin(name) == pin)


def pin_problems(lines: list[Equivalent], pins: MutantPins, path: Path | None = None) -> list[str]:
    """One line per equivalent that no longer names the mutant it was judged on (or was never
    pinned), among the modules with results in ``pins``; the others cannot be checked here."""
    path = path or EQUIVALENTS
    problems = []
    for line in lines:
        where = f"{path.name} line {line.lineno}: {line.name}"
        mutated = pins.mutated_path(line.name)
        if mutated is None:
            continue
        now = pins.pin(line.name)
        if now is None:
            problems.append(f"{where} is no mutant of {mutated} now: triage the line again")
        elif line.pin is None:
            problems.append(
                f"{where} is not pinned to its mutant: check it (`mutmut show {line.name}` in "
                f"{pins.root / slug(pins.module_of(line.name) or '')}), then run "
                "`python tools/mutation.py --pin-equivalents`"
            )
        elif now != line.pin:
            moved = [name for name in pins.named(mutated, line.pin) if name != line.name]
            problems.append(
                f"{where} was judged on the mutant with diff={line.pin}, but that name is diff={now} now "
                f"(mutmut renumbers the mutants of a changed function): "
                + (f"that diff is {', '.join(moved)} now; " if moved else "")
                + "triage the line again (`mutmut show` both)"
            )
    return problems


def pin_equivalents(root: Path, path: Path | None = None) -> int:
    """Write diff=PIN into each line of ``path`` that has none, from the results under ``root``;
    lines of modules without results there stay as they are. A wrong pin is never rewritten."""
    path = path or EQUIVALENTS
    pins = MutantPins(root, modules())
    lines = {line.lineno: line for line in read_equivalents(path)}
    text, pinned, left = path.read_text().splitlines(), 0, []
    for lineno, line in lines.items():
        if line.pin is not None:
            continue
        pin = pins.pin(line.name) if pins.mutated_path(line.name) else None
        if pin is None:
            left.append(line.name)
            continue
        text[lineno - 1] = f"{line.name} diff={pin} {line.reason}"
        pinned += 1
    path.write_text("\n".join(text) + "\n")
    print(f"{path}: pinned {pinned} line(s) from {root}")
    if left:
        print(f"not pinned (no results of their module under {root}, or no such mutant): {', '.join(left)}")
    problems = pin_problems(read_equivalents(path), pins, path)
    if problems:
        print(*problems, sep="\n")
    return 1 if problems else 0


def results(module: str, before: bool = False, root: Path = WORK) -> tuple[dict[str, int], str] | None:
    """(mutant name -> mutmut exit code, wall minutes) of the module's last run, or of its first
    one (``before``: the score before any triage; kept in ``first_run.json`` the first time the
    results of this checkout's mutants/ are read); None when it never ran."""
    work = root / slug(module)
    first = work / "first_run.json"
    if before and first.is_file():
        saved = json.loads(first.read_text())
        return saved["codes"], saved["minutes"]
    metas = sorted((work / "mutants").glob("covis_lightning/**/*.py.meta"))
    if not metas:
        return None
    codes = {}
    for meta in metas:
        codes.update(json.loads(meta.read_text())["exit_code_by_key"])
    wall = work / "wall_seconds"
    minutes = f"{int(wall.read_text()) / 60:.0f}" if wall.is_file() else "-"
    if root.resolve() == WORK and not first.is_file() and all(code is not None for code in codes.values()):
        first.write_text(json.dumps({"codes": codes, "minutes": minutes}))
    return codes, minutes


def row(module: str, codes: dict[str, int], minutes: str, equivalent: dict[str, str]) -> tuple[list[str], list[str]]:
    counts: Counter[str] = Counter()
    survivors = []
    for name, code in codes.items():
        if name in equivalent:
            verdict = "equivalent"
        elif code in TIMEOUT_CODES:
            verdict = "timeout"
        else:
            verdict = VERDICT.get(code, "not checked" if code is None else "suspicious")
        counts[verdict] += 1
        if verdict in ("survived", "no tests", "suspicious"):
            survivors.append(name)
    # a run stopped part-way: the score of the mutants it checked, said as such
    judged = len(codes) - counts["equivalent"] - counts["skipped"] - counts["not checked"]
    detected = counts["killed"] + counts["timeout"]
    score = f"{100 * detected / judged:.1f} %" if judged else "-"
    if counts["not checked"]:
        score += f" (of {judged} checked)"
    cells = [f"`{module}`", str(len(codes)), str(counts["killed"]), str(counts["timeout"]), str(counts["survived"])]
    cells += [str(counts["no tests"]), str(counts["suspicious"]), str(counts["not checked"]), str(counts["equivalent"])]
    return [*cells, score, minutes], survivors


def recorded_rows(block: str) -> dict[str, list[str]]:
    """module -> cells of the rows the table ``block`` of docs/testing.md holds now. mutants/ is
    git-ignored, so a module not run in this checkout keeps the row of the run that recorded it."""
    text = DOC.read_text()
    begin, end = (m.format(block=block) for m in MARKERS)
    if begin not in text or end not in text:
        return {}
    rows = {}
    for line in text.split(begin, 1)[1].split(end, 1)[0].splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if line.startswith("| `") and len(cells) == 11:
            rows[cells[0].strip("`")] = cells
    return rows


def table(before: bool, equivalent: dict[str, str], root: Path = WORK) -> tuple[list[str], list[str]]:
    """The table's lines, and the modules whose row was kept from docs/testing.md."""
    header = [
        "module",
        "mutants",
        "killed",
        "timeout",
        "survived",
        "no test",
        "suspicious",
        "not checked",
        "equivalent",
        "score",
        "run min",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    recorded = recorded_rows("before" if before else "current")
    not_run, kept, left = [], [], 0
    for module in modules():
        # a module's first run is recorded once: that "before" row is never rewritten, also when the
        # run stopped part-way (its score then says "of N checked"); later runs go to "current" only
        found = None if before and module in recorded else results(module, before, root)
        if found is not None:
            cells, survivors = row(module, *found, equivalent if not before else {})
            left += len(survivors)
        elif module in recorded:
            cells = recorded[module]
            left += sum(int(cells[i]) for i in (4, 5, 6))  # survived, no test, suspicious
            kept.append(f"`{module}`")
        else:
            not_run.append(f"`{module}`")
            continue
        lines.append("| " + " | ".join(cells) + " |")
    if not_run:
        lines += ["", f"Not run in this recording: {', '.join(not_run)}."]
    lines += ["", f"Mutants neither killed nor marked equivalent: {left}."]
    return lines, kept


def write_tables(root: Path = WORK) -> None:
    """The "before" (first run of each module, nothing marked equivalent) and "current" tables of
    the results under ``root``. Refused while an equivalent's pin does not match its mutant there."""
    problems = pin_problems(read_equivalents(), MutantPins(root, modules()))
    if problems:
        sys.exit("\n".join(problems))
    equivalent = equivalents()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    text = DOC.read_text()
    for block in ("current", "before"):  # current first: reading it keeps each module's first run
        lines, kept = table(block == "before", equivalent, root)
        if block == "current":
            lines.append(f"Written by `tools/mutation.py` at {stamp}, commit {commit.stdout.strip() or '?'}.")
            if kept:
                lines.append(f"Rows kept from an earlier recording (not run in this checkout): {', '.join(kept)}.")
        begin, end = (m.format(block=block) for m in MARKERS)
        if begin not in text or end not in text:
            sys.exit(f"{DOC}: no {begin} ... {end} markers for the table")
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = head + begin + "\n" + "\n".join(lines) + "\n" + end + tail
        print(f"{block}:", *lines, sep="\n")
    DOC.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help="core modules to run (keys of [tool.covis_mutation.modules])")
    parser.add_argument("--table", action="store_true", help="only rewrite the table in docs/testing.md")
    parser.add_argument(
        "--pin-equivalents",
        action="store_true",
        help="write diff=PIN into each line of tools/mutation_equivalents.txt that has none (check those first)",
    )
    parser.add_argument(
        "--results",
        type=Path,
        default=WORK,
        help="the mutants/ folder --table and --pin-equivalents read (default: this checkout's)",
    )
    args = parser.parse_args(argv)
    if args.pin_equivalents:
        return pin_equivalents(args.results)
    known = modules()
    unknown = [m for m in args.modules if m not in known]
    if unknown:
        parser.error(f"unknown module(s) {', '.join(unknown)}; pyproject.toml lists {', '.join(known)}")
    if not args.table:
        start = time.monotonic()
        for module in args.modules or list(known):
            run_module(module, known[module])
        print(f"mutation pass: {(time.monotonic() - start) / 60:.1f} min", flush=True)
    write_tables(args.results if args.table else WORK)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
