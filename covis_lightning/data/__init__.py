"""Co-VisiON data: reader + index cache, splits, datasets, DataModule, synthetic scenes."""

from .datamodule import CoVisionDataModule
from .datasets import Augment, FolderDataset, MultiviewDataset, PairwiseDataset, SeededSampler, collate_graphs
from .errors import DataFormatError
from .overlap import PoseConvention, benchmark_label, pair_fractions, reduce_fractions
from .reader import GraphRecord, OverlapSettings, load_index
from .splits import BENCHMARK_GIBSON_TEST_SCENES, load_split, make_split, write_split

__all__ = [
    "Augment",
    "BENCHMARK_GIBSON_TEST_SCENES",
    "CoVisionDataModule",
    "DataFormatError",
    "FolderDataset",
    "GraphRecord",
    "MultiviewDataset",
    "OverlapSettings",
    "PairwiseDataset",
    "PoseConvention",
    "SeededSampler",
    "SyntheticConfig",
    "benchmark_label",
    "collate_graphs",
    "generate_dataset",
    "load_index",
    "load_split",
    "make_split",
    "pair_fractions",
    "reduce_fractions",
    "write_split",
]


def __getattr__(name: str):
    # lazy, so that `python -m covis_lightning.data.synthetic` does not import itself twice
    if name in ("SyntheticConfig", "generate_dataset"):
        from . import synthetic

        return getattr(synthetic, name)
    raise AttributeError(name)
