"""Co-VGGT model: view embedder, pair features, heads, zero-shot scorer and the LightningModule."""

from covis_lightning.model.embedder import ViewEmbedder
from covis_lightning.model.experts import CoVisHead, HeadOutput
from covis_lightning.model.pair_features import gather_pair_features, pair_feature_dim, pair_features
from covis_lightning.model.zero_shot import pair_cosine, pool_tokens, zero_shot_probability

__all__ = [
    "CoVisModel",
    "CoVisOutput",
    "ViewEmbedder",
    "CoVisHead",
    "HeadOutput",
    "pair_features",
    "pair_feature_dim",
    "gather_pair_features",
    "pool_tokens",
    "pair_cosine",
    "zero_shot_probability",
]


def __getattr__(name: str):
    # The LightningModule pulls in lightning + the backbone; import it only when asked for.
    if name in ("CoVisModel", "CoVisOutput"):
        from covis_lightning.model import module

        return getattr(module, name)
    raise AttributeError(name)
