"""Predict's planning stage (model/predict_plan.py), through the narrow interface the model hands it."""

from __future__ import annotations

import lightning as L
from model_helpers import counted_predict, random_photos

from covis_lightning.model import predict_candidates
from covis_lightning.model.predict_plan import PredictModel, PredictPlan, PredictSettings, plan_predict


def test_a_test_set_has_no_planning_stage():
    """Only a photo folder (FolderDataset) is planned; anything else is left as it is."""
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False)
    untouchable = PredictModel(descriptors=None, weights_fingerprint=None, architecture={})  # type: ignore[arg-type]
    assert plan_predict(trainer, object(), PredictSettings(candidates="retrieval", window=4), untouchable) == (
        PredictPlan()
    )


def test_retrieval_descriptors_come_from_the_deepest_layer_a_head_reads(tmp_path, monkeypatch):
    layers_asked = []
    real = predict_candidates.view_descriptors

    def recording(backbone, layer, **kwargs):
        layers_asked.append((layer, kwargs.get("pooling")))
        return real(backbone, layer, **kwargs)

    monkeypatch.setattr(predict_candidates, "view_descriptors", recording)
    photos = random_photos(tmp_path / "photos")
    model, _, _ = counted_predict(tmp_path, photos, "retrieval", "pred")  # tiny, layers "all"
    assert model.layers == [1, 2, 3, 4]
    # one descriptor per photo, at layer 4 (not the first layer a head reads), mean and max pooled
    # (with the expansion it kept more of every-pair predict's selection than the mean: benchmarks/RESULTS.md)
    assert layers_asked == [(4, "mean_max")] * 9
