"""The plateau schedule every run with ``model.scheduler=plateau`` uses, one per head.

``Plateau`` is ReduceLROnPlateau (mode max, torch's defaults) on ONE head's own monitor
(``val[/<head>]/auc_per_graph``), lowering only the parameter groups it is given: in a head bank
one head's plateau never moves another's lr. Its state is saved per head in the checkpoint
(``covis_heads``), so an exact resume continues each schedule.
"""

from __future__ import annotations

import math
from typing import Any


class Plateau:
    """ReduceLROnPlateau(mode="max", threshold=1e-4 relative, cooldown 0, min_lr 0) for one head."""

    def __init__(self, patience: int, factor: float, threshold: float = 1e-4, eps: float = 1e-8) -> None:
        self.patience, self.factor, self.threshold, self.eps = patience, factor, threshold, eps
        self.best = -math.inf
        self.num_bad_epochs = 0

    def step(self, value: float, groups: list[dict]) -> None:
        if value > self.best * (1.0 + self.threshold):  # torch's "rel" rule (-inf at the start)
            self.best, self.num_bad_epochs = value, 0
        else:
            self.num_bad_epochs += 1
        if self.num_bad_epochs > self.patience:
            for group in groups:
                old = float(group["lr"])
                new = old * self.factor
                if old - new > self.eps:
                    group["lr"] = new
            self.num_bad_epochs = 0

    def state_dict(self) -> dict[str, Any]:
        return {"best": self.best, "num_bad_epochs": self.num_bad_epochs}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best = float(state.get("best", -math.inf))
        self.num_bad_epochs = int(state.get("num_bad_epochs", 0))


__all__ = ["Plateau"]
