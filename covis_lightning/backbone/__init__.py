"""Clean-room VGGT aggregator backbone: presets, weights, preprocessing, layer specs."""

from .aggregator import PRESETS, Aggregator, build_aggregator, realistic_scales
from .layer_spec import parse_layers
from .pooling import pool_tokens
from .precision import PRECISIONS, resolve_precision
from .preprocess import ImageLoadError, load_image, preprocess_image, preprocess_images
from .reuse import PatchTokenCache
from .weights import WeightLoadError, load_aggregator_weights

__all__ = [
    "PRECISIONS",
    "PRESETS",
    "PatchTokenCache",
    "Aggregator",
    "ImageLoadError",
    "WeightLoadError",
    "build_aggregator",
    "load_aggregator_weights",
    "load_image",
    "parse_layers",
    "pool_tokens",
    "preprocess_image",
    "preprocess_images",
    "realistic_scales",
    "resolve_precision",
]
