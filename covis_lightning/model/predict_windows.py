"""Multiview windows: a photo folder scored W photos per backbone pass (the paper's multiview mode).

A multiview checkpoint (``data.mode=multiview``) scores every pair of a window from ONE backbone
pass over the window's views. By default a folder is one window of all its photos: one pass of
N views (memory and global-attention cost grow with N). ``model.predict_window W`` scores it as
windows of at most W photos instead (``covering_windows``):

- the photos, in folder order, are cut into blocks of ``W // 2``; each window is the union of
  two blocks, one window per pair of blocks, so EVERY pair of photos shares at least one window
  (a cross-block pair exactly one, a pair inside a block every window of its block: b - 1 of
  them for b blocks). A folder of at most W photos is one window of all photos, the one-pass
  result. Window passes: C(b, 2) for b = ceil(N / (W // 2)), each of at most W views
  (N = 10, W = 4: 10 passes of 4 views, against 45 pair passes or one pass of 10);
- the rule for a pair seen in several windows: its probability is the MEAN of the calibrated
  probabilities of the distinct windows that hold it (its top layer: the first of those windows,
  in window order). Why the mean: each window shows the pair with different context views, and
  the paper traces multiview's weaker calibration to noisy, context-compressed per-view
  embeddings (Sec. 5.2); the mean of several such estimates lowers that noise and stays a
  probability in [0, 1], where the max would bias pairs toward co-visible and "one window"
  would depend on the photo order. Windows are told apart by their views, so a window that the
  DDP sampler's padding repeats counts once; sums run in sorted window order, so the result is
  the same on one device and on several;
- each photo's patch stage runs once, whatever the number of its windows (the model's
  ``PatchTokenCache``, as for pairs), so windows cost N patch-stage passes plus C(b, 2)
  frame/global passes of W views.

The folder's photo order decides the blocks (sorted file names, ``data.reader.list_images``);
the windows only ensure every pair is scored. A Co-VisiON test set in multiview mode is scored
graph by graph as in evaluation; windows apply to a ``data.predict_folder``.
"""

from __future__ import annotations

import logging
import math

log = logging.getLogger(__name__)


def check_window_setting(window: int | None) -> None:
    if window is None:
        return
    if isinstance(window, bool) or not isinstance(window, int) or window < 2:
        raise ValueError(f"model.predict_window must be an integer >= 2 (photos per pass) or null, got {window!r}")


def covering_windows(n: int, window: int) -> list[list[int]]:
    """Windows (sorted photo indices) of at most ``window`` of ``n`` photos such that every pair
    (i, j) lies inside at least one: the pairs of blocks of ``window // 2`` (see the module doc).

    >>> covering_windows(5, 8)
    [[0, 1, 2, 3, 4]]
    >>> covering_windows(6, 4)
    [[0, 1, 2, 3], [0, 1, 4, 5], [2, 3, 4, 5]]
    """
    check_window_setting(window)
    if n <= window:
        return [list(range(n))]
    half = window // 2
    blocks = [list(range(start, min(start + half, n))) for start in range(0, n, half)]
    return [blocks[a] + blocks[b] for a in range(len(blocks)) for b in range(a + 1, len(blocks))]


def window_passes(n: int, window: int | None) -> int:
    """Backbone passes a folder of ``n`` photos takes: 1 without windows, C(b, 2) with them."""
    if window is None or n <= window:
        return 1
    return math.comb(math.ceil(n / (window // 2)), 2)


def plan_windows(dataset, window: int | None) -> None:
    """Give a multiview ``FolderDataset`` its windows (none set: one window of every photo); logs the plan."""
    n = len(dataset.files)
    if window is None:
        log.info("predict: multiview, all %d photos in one backbone pass (model.predict_window sets windows)", n)
        return
    windows = covering_windows(n, window)
    dataset.set_windows(windows)
    log.info(
        "predict windows: %d photos in %d backbone pass(es) of at most %d photos (model.predict_window=%d); "
        "every pair in at least one, a pair in several gets the mean probability",
        n,
        len(windows),
        max(len(w) for w in windows),
        window,
    )


__all__ = ["check_window_setting", "covering_windows", "plan_windows", "window_passes"]
