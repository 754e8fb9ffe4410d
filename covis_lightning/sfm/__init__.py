"""The pycolmap side of pair selection: ``reconstruct`` (a photo folder + pairs.txt -> a model)
and ``compare`` (the pair-selection experiment).

Light imports only: pycolmap is loaded lazily by :mod:`covis_lightning.sfm.colmap`. The selection
policies and the pairs.txt format have one home, :mod:`covis_lightning.pairs` (the predict writer
uses them too); import them from there.
"""
