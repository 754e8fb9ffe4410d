"""covis_lightning: Co-VGGT co-visibility prediction as a PyTorch Lightning suite."""

__version__ = "0.1.0"
