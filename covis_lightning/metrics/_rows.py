"""Per-graph row states shared by the graph-keyed metrics.

A per-graph state is a list of 2-D tensors ``[n, 1 + K]``: column 0 holds the graph id, the
other K columns are additive statistics (histogram counts, overlap sums). Rows with the same id
are summed ("compacted"). This keeps memory at O(graphs seen x K) however many batches arrive,
and makes DDP exact: ranks gather their rows (uneven counts are fine), then compaction merges a
graph whose pairs were split over several ranks.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics.utilities.data import dim_zero_cat

from covis_lightning.metrics._sync import ListStateSync

# Compact once this many row blocks are pending: amortises the unique/index_add cost.
COMPACT_EVERY = 16


def compact_rows(rows: Tensor) -> Tensor:
    """Sum rows that share the id in column 0. rows [n, 1+K] -> [g, 1+K], ids sorted."""
    ids, inverse = torch.unique(rows[:, 0], return_inverse=True)  # ids keep the rows' dtype
    summed = rows.new_zeros(ids.numel(), rows.shape[1] - 1)
    summed.index_add_(0, inverse, rows[:, 1:])
    return torch.cat([ids.unsqueeze(1), summed], dim=1)


class RowStateMixin(ListStateSync):
    """Metric with list states of per-graph rows; subclasses call ``_append_rows``.

    ``_row_specs`` maps state name -> (row width, dtype). Before a DDP sync each rank sends its
    rows as one compacted, correctly typed block (zero rows on an idle rank; see metrics._sync).
    """

    _row_specs: dict[str, tuple[int, torch.dtype]] = {}

    def _add_row_state(self, name: str, width: int, dtype: torch.dtype) -> None:
        if "_row_specs" not in self.__dict__:  # per instance, never the shared class default
            self._row_specs = {}
        self._row_specs[name] = (width, dtype)
        self.add_state(name, default=[], dist_reduce_fx="cat")

    def _append_rows(self, name: str, rows: Tensor) -> None:
        state = getattr(self, name)
        if isinstance(state, Tensor):  # after a sync / merge the list may have become a tensor
            state = [state]
            setattr(self, name, state)
        state.append(rows)
        if len(state) >= COMPACT_EVERY:
            setattr(self, name, [compact_rows(torch.cat(state, dim=0))])

    def _rows(self, name: str) -> Tensor:
        width, dtype = self._row_specs[name]
        state = getattr(self, name)
        if isinstance(state, list) and len(state) == 0:
            return torch.zeros(0, width, dtype=dtype, device=self.device)
        return compact_rows(dim_zero_cat(state).reshape(-1, width).to(dtype))

    def _sync_blocks(self) -> dict[str, Tensor]:
        return {name: self._rows(name) for name in self._row_specs if isinstance(getattr(self, name), list)}
