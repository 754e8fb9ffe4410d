"""CSV and markdown tables of the SfM experiment (columns of the supplement's table).

Mean +- std over scenes use the sample standard deviation (ddof = 1; 0 for one scene).
A scene where a method built no model has reprojection error nan; means skip it and the
table says over how many scenes the reprojection mean was taken.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from covis_lightning.io import atomic_write_text

CSV_COLUMNS = (
    "scene",
    "method",
    "budget",
    "selection",
    "n_images",
    "n_pairs",
    "verified_pairs",
    "verification_ratio",
    "registered_images",
    "points3d",
    "mean_reproj_error",
    "n_models",
    "pairs_connected",
    "time_extract_s",
    "time_match_s",
    "time_map_s",
    "time_s",
    "model_dir",
)
METHOD_LABELS = {
    "exhaustive": "Exhaustive",
    "random": "Random top-k",
    "retrieval": "Retrieval top-k",
    "covggt": "Co-VGGT top-k",
}
# (column title, row key, format)
SUMMARY_COLUMNS = (
    ("Reg. imgs", "registered_images", ".1f"),
    ("Points", "points3d", ".0f"),
    ("Verif. ratio", "verification_ratio", ".3f"),
    ("Reproj.", "mean_reproj_error", ".3f"),
    ("Time (s)", "time_s", ".1f"),
)


def mean_std(values: list[float]) -> tuple[float, float, int]:
    """(mean, sample std, count) over the finite values; (nan, nan, 0) when none."""
    arr = np.array([v for v in values if v is not None and math.isfinite(float(v))], dtype=float)
    if arr.size == 0:
        return float("nan"), float("nan"), 0
    std = float(arr.std(ddof=1)) if arr.size > 1 else 0.0
    return float(arr.mean()), std, int(arr.size)


def to_csv(rows: list[dict]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow(row)
    return buffer.getvalue()


def _methods_in_order(rows: list[dict]) -> list[str]:
    seen = [r["method"] for r in rows]
    known = [m for m in METHOD_LABELS if m in seen]
    return known + sorted(set(seen) - set(known))


def summary_table(rows: list[dict]) -> str:
    """Markdown mean +- std table, one line per method, plus coverage vs exhaustive."""
    methods = _methods_in_order(rows)
    exhaustive = [r for r in rows if r["method"] == "exhaustive"]
    ex_reg = mean_std([r["registered_images"] for r in exhaustive])[0] if exhaustive else float("nan")
    ex_pts = mean_std([r["points3d"] for r in exhaustive])[0] if exhaustive else float("nan")
    head = ["Selection", "Budget", "Scenes"] + [c[0] for c in SUMMARY_COLUMNS] + ["Reg. / exh.", "Points / exh."]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        cells = [METHOD_LABELS.get(method, method), f"{100 * float(mine[0]['budget']):.0f}%", str(len(mine))]
        for _, key, fmt in SUMMARY_COLUMNS:
            mean, std, count = mean_std([r[key] for r in mine])
            cell = f"{mean:{fmt}} ± {std:{fmt}}"
            if count < len(mine):
                cell += f" (n={count})"
            cells.append(cell)
        reg = mean_std([r["registered_images"] for r in mine])[0]
        pts = mean_std([r["points3d"] for r in mine])[0]
        cells.append(f"{reg / ex_reg:.0%}" if math.isfinite(ex_reg) and ex_reg > 0 else "-")
        cells.append(f"{pts / ex_pts:.0%}" if math.isfinite(ex_pts) and ex_pts > 0 else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def per_scene_table(rows: list[dict]) -> str:
    head = [
        "Scene",
        "Method",
        "Images",
        "Pairs",
        "Verified",
        "Verif. ratio",
        "Reg. imgs",
        "Points",
        "Reproj.",
        "Models",
        "Time (s)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append(
            "| "
            + " | ".join(
                [
                    r["scene"],
                    r["method"],
                    str(r["n_images"]),
                    str(r["n_pairs"]),
                    str(r["verified_pairs"]),
                    f"{r['verification_ratio']:.3f}",
                    str(r["registered_images"]),
                    str(r["points3d"]),
                    f"{r['mean_reproj_error']:.3f}",
                    str(r["n_models"]),
                    f"{r['time_s']:.2f}",
                ]
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def to_markdown(rows: list[dict], settings: dict) -> str:
    selections = {r["method"]: r["selection"] for r in rows}
    parts = ["# SfM pair selection (COLMAP incremental mapping)", ""]
    parts += [f"- {key}: `{value}`" for key, value in settings.items()]
    parts += [f"- selection of `{m}`: {sel}" for m, sel in selections.items()]
    parts += [
        "- verification ratio: pairs with a valid two-view geometry and >= "
        f"{settings.get('colmap', {}).get('min_num_inliers', 15)} inliers / pairs tried",
        "- reg. imgs / points / reproj.: largest model; time: extraction + matching + mapping",
        "",
        "## Mean ± std over scenes",
        "",
        summary_table(rows),
        "## Per scene",
        "",
        per_scene_table(rows),
    ]
    return "\n".join(parts)


def write_reports(rows: list[dict], out: str | Path, settings: dict) -> None:
    """``results.csv`` and ``results.md`` in ``out`` (atomic)."""
    out = Path(out)
    atomic_write_text(out / "results.csv", to_csv(rows))
    atomic_write_text(out / "results.md", to_markdown(rows, settings))
