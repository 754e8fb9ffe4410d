"""Check a Co-VisiON copy: does depth + pose reprojection reproduce its GroundTruth.csv labels?

    python -m covis_lightning.data.check ROOT [ROOT ...] [--yaw-sign -1] [--depth-scale 10] ...

The overlap ratio behind the difficulty bins (paper Table 3) comes from reprojecting
``saved_dep.npy`` with ``saved_pose.npy`` under an ASSUMED pose convention
(``overlap.PoseConvention``). The labels come from the benchmark's own renderer. If the
convention is right, the benchmark's labelling rule applied to the reprojected fractions,
``f_ij * f_ji > 0.01``, gives back the CSV labels; if it is wrong (yaw sense, depth units,
ray-length depth) agreement collapses towards chance. This command prints the convention it
assumed, per-graph agreement, and a verdict; exit status 0 = PASS, 1 = FAIL.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import DataFormatError
from .overlap import LABEL_PRODUCT_THRESHOLD, PoseConvention, benchmark_label
from .reader import GraphRecord, OverlapSettings, load_index

DEFAULT_MIN_AGREEMENT = 0.9  # pooled and median per-graph; chance level on Co-VisiON is ~0.5


@dataclass(frozen=True)
class GraphCheck:
    """Agreement of one graph's reprojection labels with its GroundTruth.csv labels."""

    name: str
    pairs: int
    agree: int
    csv_positive: int
    reprojected_positive: int

    @property
    def agreement(self) -> float:
        return self.agree / self.pairs if self.pairs else float("nan")


@dataclass(frozen=True)
class CheckResult:
    convention: PoseConvention
    graphs: list[GraphCheck]
    without_geometry: list[str]  # graphs with no usable depth / pose: not checked
    min_agreement: float

    @property
    def pooled_agreement(self) -> float:
        pairs = sum(g.pairs for g in self.graphs)
        return sum(g.agree for g in self.graphs) / pairs if pairs else float("nan")

    @property
    def median_agreement(self) -> float:
        values = [g.agreement for g in self.graphs if g.pairs]
        return statistics.median(values) if values else float("nan")

    @property
    def passed(self) -> bool:
        pooled, median = self.pooled_agreement, self.median_agreement
        return bool(self.graphs) and pooled >= self.min_agreement and median >= self.min_agreement

    def failing_graphs(self) -> list[GraphCheck]:
        return [g for g in self.graphs if g.agreement < self.min_agreement]


def check_graph(graph: GraphRecord) -> GraphCheck | None:
    """None when the graph has no reprojected fractions (depth or pose missing / unusable)."""
    if graph.fractions is None:
        return None
    predicted = benchmark_label(np.asarray(graph.fractions, dtype=np.float64))
    labels = np.asarray(graph.labels, dtype=np.int64)
    return GraphCheck(
        name=graph.name,
        pairs=int(labels.size),
        agree=int((predicted == labels).sum()),
        csv_positive=int(labels.sum()),
        reprojected_positive=int(predicted.sum()),
    )


def check_roots(
    roots: Sequence[str],
    convention: PoseConvention = PoseConvention(),
    stride: int = 2,
    cache_dir: str | None = None,
    min_agreement: float = DEFAULT_MIN_AGREEMENT,
    max_graphs: int | None = None,
) -> CheckResult:
    index = load_index(list(roots), cache_dir, OverlapSettings(compute=True, stride=stride, convention=convention))
    if not index:
        raise DataFormatError(f"{list(roots)}: no graphs found (a graph is a folder with saved_obs/GroundTruth.csv)")
    checks, missing = [], []
    for graph in list(index.values())[:max_graphs]:
        result = check_graph(graph)
        if result is None:
            missing.append(graph.name)
        else:
            checks.append(result)
    return CheckResult(convention, checks, missing, min_agreement)


def format_report(result: CheckResult, show: int = 20) -> str:
    c = result.convention
    lines = [
        "Pose convention assumed (covis_lightning.data.overlap.PoseConvention):",
        f"  pose row [x, y, z, 0, yaw, 0]: position indices {c.position_indices}, yaw index {c.yaw_index} "
        f"({'degrees' if c.yaw_in_degrees else 'radians'}, sign {c.yaw_sign:+g}, yaw 0 looks along world -z, +y up)",
        f"  camera x right / y up / looks along -z; hfov {c.hfov_deg:g} deg; camera height {c.camera_height:g}",
        f"  depth: {'ray length' if c.depth_is_ray_length else 'z-depth'} x {c.depth_scale:g} m per unit; "
        f"occlusion tolerance {c.occlusion_tolerance:g}; backface test {'on' if c.backface_test else 'off'}",
        f"Label rule applied to the reprojected fractions: f_ij * f_ji > {LABEL_PRODUCT_THRESHOLD:g} (benchmark's).",
        "",
        f"{'graph':<32} {'pairs':>5} {'agree':>7} {'csv +':>6} {'reproj +':>8}",
    ]
    ordered = sorted(result.graphs, key=lambda g: g.agreement)  # worst first
    for g in ordered[:show]:
        lines.append(f"{g.name:<32} {g.pairs:>5} {g.agreement:>7.1%} {g.csv_positive:>6} {g.reprojected_positive:>8}")
    if len(ordered) > show:
        lines.append(f"... {len(ordered) - show} more graph(s) (worst shown first)")
    if result.without_geometry:
        lines.append(f"not checked (no usable saved_dep.npy / saved_pose.npy): {len(result.without_geometry)} graph(s)")
    failing = result.failing_graphs()
    lines += [
        "",
        f"graphs checked: {len(result.graphs)}; pairs: {sum(g.pairs for g in result.graphs)}; "
        f"pooled agreement {result.pooled_agreement:.1%}; median per-graph {result.median_agreement:.1%}; "
        f"below {result.min_agreement:.0%}: {len(failing)} graph(s)",
    ]
    if result.passed:
        lines.append(
            "VERDICT: PASS - reprojection under this convention reproduces GroundTruth.csv; the overlap ratios "
            "(difficulty bins, Table 3) can be trusted on this copy."
        )
    else:
        lines.append(
            "VERDICT: FAIL - reprojection under this convention does NOT reproduce GroundTruth.csv; the overlap "
            "ratios and difficulty bins would be wrong. Try another convention (--yaw-sign -1, --depth-scale, "
            "--depth-is-ray-length, --camera-height) and give the one that passes to training as "
            "data.pose_convention (e.g. --data.pose_convention.yaw_sign=-1)."
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    defaults = PoseConvention()
    parser = argparse.ArgumentParser(prog="python -m covis_lightning.data.check", description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="+", help="dataset roots or globs (as data.train_roots)")
    parser.add_argument("--stride", type=int, default=2, help="source-pixel subsampling (as data.overlap_stride)")
    parser.add_argument("--hfov", type=float, default=defaults.hfov_deg)
    parser.add_argument("--yaw-sign", type=float, default=defaults.yaw_sign, choices=(1.0, -1.0))
    parser.add_argument("--yaw-radians", action="store_true", help="yaw is stored in radians")
    parser.add_argument("--depth-scale", type=float, default=defaults.depth_scale)
    parser.add_argument("--depth-is-ray-length", action="store_true")
    parser.add_argument("--camera-height", type=float, default=defaults.camera_height)
    parser.add_argument("--min-agreement", type=float, default=DEFAULT_MIN_AGREEMENT)
    parser.add_argument("--max-graphs", type=int, default=None, help="check only the first N graphs")
    parser.add_argument("--cache-dir", default=None, help="index cache (default: the user cache)")
    parser.add_argument("--show", type=int, default=20, help="graphs listed (worst first)")
    args = parser.parse_args(argv)
    if not 0.0 < args.min_agreement <= 1.0:
        parser.error(f"--min-agreement must be in (0, 1], got {args.min_agreement}")
    convention = dataclasses.replace(
        defaults,
        hfov_deg=args.hfov,
        yaw_sign=args.yaw_sign,
        yaw_in_degrees=not args.yaw_radians,
        depth_scale=args.depth_scale,
        depth_is_ray_length=args.depth_is_ray_length,
        camera_height=args.camera_height,
    )
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    try:
        result = check_roots(args.roots, convention, args.stride, args.cache_dir, args.min_agreement, args.max_graphs)
    except DataFormatError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_report(result, args.show))
    return 0 if result.passed else 1


if __name__ == "__main__":
    sys.exit(main())
