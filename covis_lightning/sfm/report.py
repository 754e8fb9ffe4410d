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
    "policy",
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
    "choose_s",
    "time_extract_s",
    "time_match_s",
    "time_map_s",
    "match_map_s",
    "time_s",
    "model_dir",
)
METHOD_LABELS = {
    "exhaustive": "Exhaustive",
    "random": "Random",
    "retrieval": "Retrieval",
    "covggt": "Co-VGGT",
}
POLICY_LABELS = {"all": "all pairs", "topk_percent": "top-k", "mst_budget": "spanning tree + top-k"}
# (column title, row key, format)
SUMMARY_COLUMNS = (
    ("Reg. imgs", "registered_images", ".1f"),
    ("Points", "points3d", ".0f"),
    ("Verif. ratio", "verification_ratio", ".3f"),
    ("Reproj.", "mean_reproj_error", ".3f"),
    ("Choose pairs (s)", "choose_s", ".2f"),
    ("Match + map (s)", "match_map_s", ".1f"),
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


def _row_kind(row: dict) -> tuple[str, str]:
    # rows of an older results.csv have no policy: they were top-k (exhaustive: all pairs)
    return row["method"], row.get("policy") or ("all" if row["method"] == "exhaustive" else "topk_percent")


def row_label(method: str, policy: str) -> str:
    """ "Co-VGGT (spanning tree + top-k)": the method and the policy that chose its pairs."""
    return f"{METHOD_LABELS.get(method, method)} ({POLICY_LABELS.get(policy, policy)})"


def _kinds_in_order(rows: list[dict]) -> list[tuple[str, str]]:
    seen = list(dict.fromkeys(_row_kind(r) for r in rows))
    order = {m: k for k, m in enumerate(METHOD_LABELS)}
    return sorted(
        seen,
        key=lambda kind: (
            order.get(kind[0], len(order)),
            kind[0],
            list(POLICY_LABELS).index(kind[1]) if kind[1] in POLICY_LABELS else 9,
        ),
    )


def summary_table(rows: list[dict]) -> str:
    """Markdown mean +- std table, one line per method, plus coverage vs exhaustive."""
    exhaustive = [r for r in rows if r["method"] == "exhaustive"]
    ex_reg = mean_std([r["registered_images"] for r in exhaustive])[0] if exhaustive else float("nan")
    ex_pts = mean_std([r["points3d"] for r in exhaustive])[0] if exhaustive else float("nan")
    head = ["Selection", "Budget", "Scenes"] + [c[0] for c in SUMMARY_COLUMNS] + ["Reg. / exh.", "Points / exh."]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for kind in _kinds_in_order(rows):
        mine = [r for r in rows if _row_kind(r) == kind]
        cells = [row_label(*kind), f"{100 * float(mine[0]['budget']):.0f}%", str(len(mine))]
        for _, key, fmt in SUMMARY_COLUMNS:
            mean, std, count = mean_std([r.get(key, float("nan")) for r in mine])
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
        "Selection",
        "Images",
        "Pairs",
        "Verified",
        "Verif. ratio",
        "Reg. imgs",
        "Points",
        "Reproj.",
        "Models",
        "Choose (s)",
        "Match + map (s)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append(
            "| "
            + " | ".join(
                [
                    r["scene"],
                    row_label(*_row_kind(r)),
                    str(r["n_images"]),
                    str(r["n_pairs"]),
                    str(r["verified_pairs"]),
                    f"{r['verification_ratio']:.3f}",
                    str(r["registered_images"]),
                    str(r["points3d"]),
                    f"{r['mean_reproj_error']:.3f}",
                    str(r["n_models"]),
                    f"{float(r.get('choose_s', float('nan'))):.2f}",
                    f"{float(r.get('match_map_s', r.get('time_s', float('nan')))):.2f}",
                ]
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def to_markdown(rows: list[dict], settings: dict) -> str:
    selections = {row_label(*_row_kind(r)): r["selection"] for r in rows}
    parts = ["# SfM pair selection (COLMAP incremental mapping)", ""]
    parts += [f"- {key}: `{value}`" for key, value in settings.items()]
    parts += [f"- {label}: {sel}" for label, sel in selections.items()]
    parts += [
        "- verification ratio: pairs with a valid two-view geometry and >= "
        f"{settings.get('colmap', {}).get('min_num_inliers', 15)} inliers / pairs tried",
        "- reg. imgs / points / reproj.: largest model",
        "- choose pairs: predict's share of its wall time (Co-VGGT), descriptors + selection (retrieval), "
        "selection (random); match + map: COLMAP feature extraction + matching + mapping",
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
