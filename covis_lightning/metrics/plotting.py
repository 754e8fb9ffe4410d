"""The metrics' ``plot()`` figures, in torchmetrics' convention: draw on ``ax`` when given (else a
new figure) and return ``(fig, ax)``. matplotlib is imported only when a figure is drawn.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor


def _axes(ax: Any) -> tuple[Any, Any]:
    if ax is not None:
        return ax.get_figure(), ax
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(5.5, 4))


def plot_iou_curve(
    thresholds: Tensor, curve: Tensor, ax: Any = None, label: str = "", floor: float | None = None
) -> tuple[Any, Any]:
    """One IoU-vs-threshold line labelled with IoU*, tau* and AUC; IoU* marked with a dot.

    ``floor`` (the positive rate) draws a dotted line: the IoU every scorer reaches at tau = 0.
    """
    from covis_lightning.metrics.functional import trapezoid_auc

    fig, ax = _axes(ax)
    x = torch.as_tensor(thresholds, dtype=torch.float64).cpu()
    y = torch.as_tensor(curve, dtype=torch.float64).cpu()
    finite = torch.isfinite(y)
    # IoU lies in [0, 1]: a fill of -1 keeps nan points from being the best (all nan: the first point)
    best = int(torch.argmax(torch.where(finite, y, torch.full_like(y, -1.0))))
    auc = float(trapezoid_auc(y, x))
    text = f"IoU*={float(y[best]):.3f} @ {float(x[best]):.2f}, AUC={auc:.3f}"
    (line,) = ax.plot(x.numpy(), y.numpy(), label=f"{label}: {text}" if label else text)
    ax.plot(float(x[best]), float(y[best]), "o", color=line.get_color())
    if floor is not None:
        ax.axhline(floor, color=line.get_color(), linestyle=":", linewidth=1, label=f"IoU floor {floor:.3f}")
    ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="threshold tau", ylabel="graph IoU")
    ax.legend(fontsize=7, loc="lower left")
    return fig, ax


def plot_reliability(reliability: dict[str, Tensor], ax: Any = None) -> tuple[Any, Any]:
    """Reliability diagram: the positive rate of each filled bin against its mean confidence."""
    fig, ax = _axes(ax)
    edges = reliability["edges"].double().cpu()
    centers, widths = (edges[:-1] + edges[1:]) / 2, edges[1:] - edges[:-1]
    filled = (reliability["count"] > 0).cpu()
    accuracy = reliability["accuracy"].double().cpu()
    confidence = reliability["confidence"].double().cpu()
    ax.bar(
        centers[filled].numpy(),
        accuracy[filled].numpy(),
        widths[filled].numpy(),
        edgecolor="black",
        alpha=0.7,
        label="positive rate",
    )
    ax.plot([0, 1], [0, 1], "k--", label="perfect calibration")
    ax.plot(
        confidence[filled].numpy(),
        accuracy[filled].numpy(),
        "o-",
        color="tab:orange",
        label="(bin mean confidence, positive rate)",
    )
    ax.set(
        xlim=(0, 1),
        ylim=(0, 1),
        xlabel="predicted probability",
        ylabel="fraction positive",
        title="reliability diagram",
    )
    ax.legend(fontsize=7, loc="upper left")
    return fig, ax
