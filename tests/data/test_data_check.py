"""`python -m covis_lightning.data.check`: reprojection labels against GroundTruth.csv."""

from __future__ import annotations

import shutil
import subprocess
import sys

from covis_lightning.data.check import check_roots, main
from covis_lightning.data.overlap import PoseConvention


def test_synthetic_data_passes_under_the_default_convention(synthetic_root, tmp_path, capsys):
    assert main([str(synthetic_root.gibson_root), "--cache-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "VERDICT: PASS" in out
    assert "yaw index 4 (degrees, sign +1, yaw 0 looks along world -z" in out  # the convention it assumed
    assert "f_ij * f_ji > 0.01" in out
    result = check_roots([str(synthetic_root.gibson_root)], cache_dir=str(tmp_path))
    gibson = {name for name in synthetic_root.labels if name.startswith("Synth")}
    assert result.pooled_agreement > 0.95 and {g.name for g in result.graphs} == gibson


def test_a_wrong_pose_convention_fails(synthetic_root, tmp_path, capsys):
    assert main([str(synthetic_root.gibson_root), "--cache-dir", str(tmp_path), "--yaw-sign", "-1"]) == 1
    out = capsys.readouterr().out
    assert "VERDICT: FAIL" in out and "sign -1" in out
    wrong = check_roots([str(synthetic_root.gibson_root)], PoseConvention(yaw_sign=-1.0), cache_dir=str(tmp_path))
    assert wrong.pooled_agreement < 0.8 and not wrong.passed


def test_agreement_is_measured_against_the_csv_labels(synthetic_root, tmp_path):
    root = tmp_path / "gvgg"
    shutil.copytree(synthetic_root.gibson_root, root)
    csv = sorted(root.rglob("GroundTruth.csv"))[0]
    lines = csv.read_text().splitlines()
    flipped = [lines[0]] + [f"{r.rsplit(',', 1)[0]},{1 - int(r.rsplit(',', 1)[1])}" for r in lines[1:]]
    csv.write_text("\n".join(flipped) + "\n")
    result = check_roots([str(root)], cache_dir=str(tmp_path / "cache"))
    worst = min(result.graphs, key=lambda g: g.agreement)
    assert worst.name == f"{csv.parents[2].name}/{csv.parents[1].name}"
    assert worst.agreement < 0.2  # every label inverted: (almost) nothing agrees
    assert sum(g.agreement < 0.9 for g in result.graphs) == 1


def test_graphs_without_depth_are_listed_and_a_missing_root_is_one_error(synthetic_root, tmp_path, capsys):
    root = tmp_path / "gvgg"
    shutil.copytree(synthetic_root.gibson_root, root)
    depth = sorted(root.rglob("saved_dep.npy"))[0]
    depth.unlink()
    result = check_roots([str(root)], cache_dir=str(tmp_path / "cache"))
    assert len(result.without_geometry) == 1
    assert main([str(root), "--cache-dir", str(tmp_path / "cache")]) == 0
    assert "not checked (no usable saved_dep.npy / saved_pose.npy): 1 graph(s)" in capsys.readouterr().out
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([str(empty), "--cache-dir", str(tmp_path / "cache")]) == 2
    assert "error:" in capsys.readouterr().err


def test_module_entry_point(synthetic_root, tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "covis_lightning.data.check",
            str(synthetic_root.gibson_root),
            "--max-graphs",
            "3",
            "--cache-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "graphs checked: 3" in done.stdout


def test_verdict_needs_both_the_pooled_and_the_median_agreement():
    """One big agreeing graph must not hide most graphs disagreeing, nor the reverse."""
    from covis_lightning.data.check import CheckResult, GraphCheck

    def result(*graphs):
        checks = [GraphCheck(f"g{k}", pairs, agree, 0, 0) for k, (pairs, agree) in enumerate(graphs)]
        return CheckResult(PoseConvention(), checks, [], 0.9)

    assert result((100, 99), (10, 10), (10, 9)).passed
    big_good_small_bad = result((1000, 1000), (10, 5), (10, 5))  # pooled 99 %, median 50 %
    assert big_good_small_bad.pooled_agreement > 0.9 and not big_good_small_bad.passed
    small_good_big_bad = result((10, 10), (10, 10), (1000, 0))  # median 100 %, pooled 2 %
    assert small_good_big_bad.median_agreement == 1.0 and not small_good_big_bad.passed
    assert not result().passed  # nothing checked is no PASS
