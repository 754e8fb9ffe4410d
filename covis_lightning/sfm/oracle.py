"""Oracle score matrices: ground-truth co-visibility from depth + pose, in predict's layout.

    python -m covis_lightning.sfm.oracle --scenes ROOT --out SCORES_DIR

For every Co-VisiON graph (``saved_obs`` with ``saved_dep.npy`` and ``saved_pose.npy``)
writes ``SCORES_DIR/{scene}/scores.npy`` with score = sqrt(f_ij * f_ji), the geometric mean
of the two co-visible fractions (``covis_lightning.data.overlap``, default pose
convention). Feeding it to ``python -m covis_lightning.sfm --scores SCORES_DIR`` gives the
upper bound a perfect co-visibility model would reach, and lets the SfM path run before a
head is trained. It is NOT a model's prediction: label such rows as oracle.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from covis_lightning.io import atomic_save_npy
from covis_lightning.pairs.selection import all_pairs
from covis_lightning.sfm.scenes import Scene, discover_scenes

log = logging.getLogger(__name__)


def oracle_scores(scene: Scene, stride: int = 2) -> np.ndarray:
    """[N, N] geometric-mean co-visible fraction of ``scene`` (diagonal 1)."""
    from covis_lightning.data.overlap import pair_fractions

    depths = np.load(scene.image_root / "saved_dep.npy", allow_pickle=False)
    poses = np.load(scene.image_root / "saved_pose.npy", allow_pickle=False)
    if len(depths) != scene.n_images or len(poses) != scene.n_images:
        raise ValueError(
            f"{scene.image_root}: {len(depths)} depth maps and {len(poses)} poses for {scene.n_images} views"
        )
    pairs = all_pairs(scene.n_images)
    fractions = pair_fractions(depths, poses, pairs, stride=stride)
    scores = np.eye(scene.n_images)
    for (i, j), (f_ij, f_ji) in zip(pairs, fractions):
        scores[i, j] = scores[j, i] = np.sqrt(f_ij * f_ji)
    return scores


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", nargs="+", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--stride", type=int, default=2, help="pixel stride of the reprojection")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for scene in discover_scenes(args.scenes):
        atomic_save_npy(Path(args.out) / scene.name / "scores.npy", oracle_scores(scene, args.stride))
        log.info("%s: oracle scores for %d views", scene.name, scene.n_images)
    return 0


if __name__ == "__main__":
    sys.exit(main())
