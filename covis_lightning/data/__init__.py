"""Co-VisiON data: reader + index cache, splits, datasets, DataModule, synthetic scenes."""

from ..errors import DataFormatError
from .overlap import PoseConvention, benchmark_label, pair_fractions, reduce_fractions
from .reader import GraphRecord, OverlapSettings, load_index
from .splits import BENCHMARK_GIBSON_TEST_SCENES, load_split, make_split, write_split

__all__ = [
    "Augment",
    "Batch",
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
    "eval_sampler",
    "generate_dataset",
    "load_index",
    "load_split",
    "make_split",
    "pair_fractions",
    "predict_sampler",
    "reduce_fractions",
    "write_split",
]


_LAZY = {
    # torch / Lightning modules load on first use, so that the light readers (reader, overlap)
    # cost no Lightning import for `python -m covis_lightning.sfm`; synthetic is lazy so that
    # `python -m covis_lightning.data.synthetic` does not import itself twice
    "CoVisionDataModule": "datamodule",
    "Augment": "datasets",
    "Batch": "batch",
    "FolderDataset": "datasets",
    "MultiviewDataset": "datasets",
    "PairwiseDataset": "datasets",
    "SeededSampler": "samplers",
    "eval_sampler": "samplers",
    "predict_sampler": "samplers",
    "collate_graphs": "datasets",
    "SyntheticConfig": "synthetic",
    "generate_dataset": "synthetic",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(name)
