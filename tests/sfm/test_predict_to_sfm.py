"""HM3D predict -> sfm: the graphs predict writes are the scenes the SfM tool finds (same names,
no '.basis'; same view order), so every score matrix is picked up."""

from __future__ import annotations

import yaml

from covis_lightning.cli import main as cli_main
from covis_lightning.sfm.scenes import discover_scenes, load_scene_scores


def test_hm3d_predict_output_is_found_by_sfm(synthetic_root, tmp_path, monkeypatch, caplog):
    monkeypatch.chdir(tmp_path)
    config = {
        "trainer": {"accelerator": "cpu", "devices": 1, "enable_progress_bar": False, "logger": False},
        "model": {"backbone": "tiny", "head": "zero_shot", "layers": "all"},
        "data": {
            "mode": "pairwise",
            "train_roots": [f"{synthetic_root.hm3d_root}/part*"],
            "split_file": str(synthetic_root.hm3d_split),
            "image_size": 28,
            "batch_size": 64,
            "cache_dir": str(tmp_path / "cache"),
        },
    }
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(config))
    out = tmp_path / "pred"
    cli_main(["predict", "-c", str(tmp_path / "cfg.yaml"), f"--model.predict_dir={out}"])
    written = sorted(str(p.parent.relative_to(out)) for p in out.rglob("scores.npy"))
    assert written and all(".basis" not in name for name in written)
    scenes = {s.name: s for s in discover_scenes([synthetic_root.hm3d_root])}
    assert set(written) <= set(scenes)  # every predicted graph is a scene sfm knows by that name
    for name in written:
        scores = load_scene_scores(out, scenes[name])  # also checks edges.csv's view names against the scene
        assert scores is not None and scores.shape == (scenes[name].n_images,) * 2
    assert "no score matrix" not in caplog.text
