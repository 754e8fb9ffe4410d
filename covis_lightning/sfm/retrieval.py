"""Global-descriptor retrieval: the image-retrieval baseline (the paper used NetVLAD).

A scene's N images each get one L2-normalised descriptor; the pair score is the cosine
similarity, an N x N matrix fed to the same top-k% selection as Co-VGGT's scores.

Descriptors (the experiment's output names the one used):
- ``"backbone"``: zero-shot VGGT features. Each image alone (S = 1, so the descriptor does
  not depend on which other images are in the scene) goes through the aggregator; the
  patch tokens of one layer [P_tok, 2C] are mean-pooled to [2C]. Without trained weights
  the features are those of a random network, so ``auto`` never picks this.
- ``"colour_hist"``: an 8 x 8 x 8 joint RGB histogram with the Hellinger (square-root)
  map, 512-d. Weak but dependency-free; it is the fallback.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

DESCRIPTORS = ("auto", "backbone", "colour_hist")


@dataclass
class RetrievalConfig:
    descriptor: str = "auto"  # "auto" | "backbone" | "colour_hist"
    backbone_preset: str = "vggt-1b"
    backbone_weights: str | None = None  # .safetensors / .pt / hub id; None = untrained
    backbone_layer: int | None = None  # 1-based; None = deepest
    image_size: int = 518
    histogram_bins: int = 8


def _l2_normalise(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def colour_histograms(paths: Sequence[Path], bins: int = 8) -> np.ndarray:
    """[N, bins^3] Hellinger-mapped joint RGB histograms (rows L2-normalised)."""
    from PIL import Image

    from covis_lightning.backbone.preprocess import large_photo_warning_quiet

    rows = []
    for path in paths:
        with large_photo_warning_quiet(), Image.open(path) as image:
            rgb = np.asarray(image.convert("RGB"), dtype=np.int64)
        q = (rgb * bins) // 256  # [H, W, 3] in [0, bins)
        codes = (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]
        hist = np.bincount(codes.ravel(), minlength=bins**3).astype(np.float64)
        rows.append(np.sqrt(hist / hist.sum()))
    return _l2_normalise(np.stack(rows))


def backbone_descriptors(paths: Sequence[Path], config: RetrievalConfig) -> np.ndarray:
    """[N, 2C] mean-pooled patch tokens of one aggregator layer, one image at a time."""
    import torch

    from covis_lightning.backbone import build_aggregator, load_image, preprocess_image
    from covis_lightning.backbone.pooling import view_descriptors

    model = build_aggregator(config.backbone_preset, weights=config.backbone_weights or None)
    if not config.backbone_weights:
        log.warning(
            "retrieval: backbone %s has NO trained weights; its descriptors are those of a random network",
            config.backbone_preset,
        )
    model.eval()
    layer = config.backbone_layer or model.depth
    size = min(config.image_size, getattr(model, "img_size", config.image_size))
    rows = []
    with torch.no_grad():
        for path in paths:
            image = preprocess_image(load_image(path), mode="square", size=size, patch_size=model.patch_size)
            rows.append(view_descriptors(model, layer, images=image[None, None])[0, 0].numpy())  # [2C]
    return _l2_normalise(np.stack(rows).astype(np.float64))


def resolve_descriptor(config: RetrievalConfig) -> str:
    """The descriptor ``auto`` stands for: backbone when weights are given and importable."""
    if config.descriptor not in DESCRIPTORS:
        raise ValueError(f"retrieval descriptor must be one of {DESCRIPTORS}, got {config.descriptor!r}")
    if config.descriptor != "auto":
        return config.descriptor
    if not config.backbone_weights:
        return "colour_hist"
    try:
        from covis_lightning.backbone import build_aggregator  # noqa: F401
    except ImportError:
        log.warning(
            "retrieval: covis_lightning.backbone.build_aggregator unavailable; falling back to colour histograms"
        )
        return "colour_hist"
    return "backbone"


def describe(config: RetrievalConfig) -> str:
    """Human-readable name of the descriptor actually used, for tables."""
    kind = resolve_descriptor(config)
    if kind == "colour_hist":
        return f"colour_hist{config.histogram_bins}^3"
    weights = Path(config.backbone_weights).name if config.backbone_weights else "untrained"
    layer = config.backbone_layer or "last"
    return f"{config.backbone_preset}[{weights}]:L{layer}-meanpool"


def retrieval_scores(paths: Sequence[Path], config: RetrievalConfig) -> np.ndarray:
    """Cosine-similarity matrix [N, N] of the images' global descriptors."""
    kind = resolve_descriptor(config)
    if kind == "backbone":
        desc = backbone_descriptors(paths, config)
    else:
        desc = colour_histograms(paths, config.histogram_bins)
    return desc @ desc.T
