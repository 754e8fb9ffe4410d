"""Clean-room VGGT aggregator backbone: presets, weights, preprocessing, layer specs."""

from .aggregator import PRESETS, Aggregator, build_aggregator
from .layers import parse_layers
from .preprocess import ImageLoadError, load_image, preprocess_image, preprocess_images
from .weights import WeightLoadError, load_aggregator_weights

__all__ = [
    "PRESETS",
    "Aggregator",
    "ImageLoadError",
    "WeightLoadError",
    "build_aggregator",
    "load_aggregator_weights",
    "load_image",
    "parse_layers",
    "preprocess_image",
    "preprocess_images",
]
