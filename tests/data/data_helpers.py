"""Helpers for the data tests: hand-made graphs in the real Co-VisiON layout."""

from __future__ import annotations

from pathlib import Path

from PIL import Image


def write_graph(
    root: Path,
    scene: str = "Adrian-1",
    floor: str = "0",
    views: int = 3,
    labels: dict | None = None,
    size: tuple[int, int] = (8, 6),
    rows: list[list[str]] | None = None,
) -> Path:
    """Write root/temp/More_vis/{scene}/{floor}/saved_obs with tiny images and a CSV.

    labels: {(i, j): label}; default: label (i + j) % 2 for the full upper triangle.
    rows: raw CSV rows after the header (overrides labels).
    """
    obs = root / "temp" / "More_vis" / scene / floor / "saved_obs"
    obs.mkdir(parents=True, exist_ok=True)
    for k in range(views):
        Image.new("RGB", size, (10 * k % 255, 50, 90)).save(obs / f"best_color_{k}.png")
    prefix = f"./temp/More_vis/{scene}/{floor}/saved_obs"
    if rows is None:
        labels = (
            labels if labels is not None else {(i, j): (i + j) % 2 for i in range(views) for j in range(i + 1, views)}
        )
        rows = [
            [f"{prefix}/best_color_{i}.png", f"{prefix}/best_color_{j}.png", str(v)] for (i, j), v in labels.items()
        ]
    text = "image_1,image_2,label\n" + "".join(",".join(r) + "\n" for r in rows)
    (obs / "GroundTruth.csv").write_text(text)
    return obs


def csv_row(scene: str, floor: str, i: int, j: int, label: str) -> list[str]:
    prefix = f"./temp/More_vis/{scene}/{floor}/saved_obs"
    return [f"{prefix}/best_color_{i}.png", f"{prefix}/best_color_{j}.png", label]
