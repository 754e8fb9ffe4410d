import logging

import numpy as np
import pytest
from PIL import Image

from covis_lightning.sfm.__main__ import parse_config
from covis_lightning.sfm.report import mean_std, summary_table
from covis_lightning.sfm.retrieval import RetrievalConfig, describe, retrieval_scores
from covis_lightning.sfm.scenes import discover_scenes, load_scene_scores


def covision_graph(root, scene="Adrian-2", floor="1", n=12):
    obs = root / "gvgg" / "temp" / "More_vis" / scene / floor / "saved_obs"
    obs.mkdir(parents=True)
    for k in range(n):
        Image.new("RGB", (8, 6), (20 * k, 0, 0)).save(obs / f"best_color_{k}.png")
    (obs / "GroundTruth.csv").write_text("image_1,image_2,label\n")
    Image.new("RGB", (8, 6)).save(obs / "not_a_view.png")
    return obs


def test_covision_views_in_numeric_order(tmp_path):
    obs = covision_graph(tmp_path)
    (scene,) = discover_scenes([tmp_path])
    assert scene.name == "Adrian-2/1" and scene.image_root == obs
    assert scene.image_names == tuple(f"best_color_{k}.png" for k in range(12))  # 10, 11 last


def test_hm3d_graph_names_agree_with_the_data_reader(tmp_path):
    """sfm names a graph as data.reader does: no '.basis' suffix, so predict's folders are found."""
    from covis_lightning.data.reader import OverlapSettings, load_index

    obs = covision_graph(tmp_path, scene="00000-BZGmYkAFNTi.basis", floor="0", n=3)
    rows = [f"best_color_{i}.png,best_color_{j}.png,1" for i in range(3) for j in range(i + 1, 3)]
    (obs / "GroundTruth.csv").write_text("image_1,image_2,label\n" + "\n".join(rows) + "\n")
    (scene,) = discover_scenes([tmp_path])
    index = load_index([str(tmp_path / "gvgg")], cache_dir=tmp_path / "cache", settings=OverlapSettings(compute=False))
    assert scene.name == "00000-BZGmYkAFNTi/0" == next(iter(index))


def test_missing_scene_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        discover_scenes([tmp_path / "nowhere"])


def test_scores_lookup_checks_shape_names_and_gaps(tmp_path, caplog):
    covision_graph(tmp_path, n=3)
    (scene,) = discover_scenes([tmp_path])
    scores_dir = tmp_path / "pred"
    assert load_scene_scores(scores_dir, scene) is None and "no score matrix" in caplog.text
    folder = scores_dir / "Adrian-2" / "1"
    folder.mkdir(parents=True)
    np.save(folder / "scores.npy", np.eye(3))
    assert load_scene_scores(scores_dir, scene).shape == (3, 3)
    # predict's edge list, in the scene's order: accepted; swapped views: refused
    header = "i,j,name_i,name_j,probability,top_layer\n"
    (folder / "edges.csv").write_text(header + "0,1,x/best_color_0.png,x/best_color_1.png,0.5,-1\n")
    assert load_scene_scores(scores_dir, scene) is not None
    (folder / "edges.csv").write_text(header + "0,1,best_color_1.png,best_color_0.png,0.5,-1\n")
    with pytest.raises(ValueError, match="view 0 is 'best_color_1.png'"):
        load_scene_scores(scores_dir, scene)
    (folder / "edges.csv").unlink()
    # NaN: a pair predict's candidate stage did not score; kept as NaN (never selected), said in the log
    gappy = np.eye(3)
    gappy[0, 2] = gappy[2, 0] = np.nan
    np.save(folder / "scores.npy", gappy)
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.scenes"):
        loaded = load_scene_scores(scores_dir, scene)
    assert np.isnan(loaded[0, 2]) and loaded[0, 1] == 0.0 and "2 of 3 pairs scored (NaN: not scored" in caplog.text
    np.save(folder / "scores.npy", np.where(np.eye(3, dtype=bool), 1.0, np.nan))
    assert load_scene_scores(scores_dir, scene) is None and "no pair is scored (all NaN)" in caplog.text
    gappy[0, 1] = gappy[1, 0] = np.inf
    np.save(folder / "scores.npy", gappy)
    with pytest.raises(ValueError, match=r"scores.npy: 1 pair\(s\) hold inf"):
        load_scene_scores(scores_dir, scene)
    np.save(folder / "scores.npy", np.eye(4))
    with pytest.raises(ValueError, match=r"shape \(4, 4\).*3 images"):
        load_scene_scores(scores_dir, scene)


def test_colour_histogram_retrieval_prefers_similar_colours(tmp_path):
    paths = []
    for k, colour in enumerate([(250, 10, 10), (10, 10, 250), (240, 20, 10)]):
        paths.append(tmp_path / f"{k}.png")
        Image.new("RGB", (16, 16), colour).save(paths[-1])
    sims = retrieval_scores(paths, RetrievalConfig(descriptor="auto"))
    assert describe(RetrievalConfig()) == "colour_hist8^3"  # auto without weights
    assert sims[0, 2] > sims[0, 1] and np.allclose(np.diag(sims), 1.0)


def test_yaml_config_defaults_and_overrides(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("scenes: [/data/gvgg]\nout: /tmp/o\nbudget: 0.3\nhfov_deg: 90\nscene-filter: [Sumas]\n")
    config, _ = parse_config(["--config", str(cfg), "--budget", "0.5"])
    assert config.scenes == ["/data/gvgg"] and config.budget == 0.5
    assert config.colmap.hfov_deg == 90 and config.scene_filter == ["Sumas"]
    cfg.write_text("scenes: [x]\nbugdet: 0.3\n")
    with pytest.raises(SystemExit) as stop:
        parse_config(["--config", str(cfg)])
    assert stop.value.code == 2 and "'bugdet' is not accepted" in capsys.readouterr().err


def test_config_files_extend_bases_and_take_one_value_for_a_list_option(tmp_path, capsys):
    """The main CLI's -c habits: ``extends`` (one path or a list) loads the bases first, options after
    -c override it, and a list option may be one YAML value; its values are checked all the same."""
    (tmp_path / "base.yaml").write_text("scenes: /data/gvgg\nbudget: 0.5\npolicy: mst_budget\n")
    (tmp_path / "list.yaml").write_text("extends: [base.yaml]\nout: /tmp/o\n")
    (tmp_path / "one.yaml").write_text("extends: base.yaml\nout: /tmp/o\nbudget: 0.2\n")
    config, _ = parse_config(["-c", str(tmp_path / "list.yaml"), "--seed", "3"])
    assert (config.scenes, config.budget, config.policies, config.seed) == (["/data/gvgg"], 0.5, ["mst_budget"], 3)
    config, _ = parse_config(["--config", str(tmp_path / "one.yaml")])
    assert config.budget == 0.2 and config.out == "/tmp/o"
    (tmp_path / "bad.yaml").write_text("extends: base.yaml\nout: /tmp/o\npolicy: top\n")
    with pytest.raises(SystemExit) as stop:
        parse_config(["-c", str(tmp_path / "bad.yaml")])
    assert stop.value.code == 2 and "--policy: invalid choice 'top'" in capsys.readouterr().err


def test_summary_mean_std_and_nan_reprojection():
    assert mean_std([1.0, 3.0]) == (2.0, pytest.approx(2**0.5), 2)
    base = dict(budget=1.0, registered_images=8, points3d=100, verification_ratio=0.9, time_s=1.0)
    rows = [
        dict(base, method="exhaustive", mean_reproj_error=0.3),
        dict(base, method="exhaustive", mean_reproj_error=0.5),
        dict(base, method="random", budget=0.3, registered_images=4, points3d=50, mean_reproj_error=float("nan")),
        dict(base, method="random", budget=0.3, registered_images=4, points3d=50, mean_reproj_error=0.2),
    ]
    table = summary_table(rows)
    assert "| Exhaustive (all pairs) | 100% | 2 | 8.0 ± 0.0 | 100 ± 0 | 0.900 ± 0.000 | 0.400 ± 0.141 |" in table
    assert "| Random (top-k) | 30% | 2 |" in table  # rows of an older csv (no policy) were top-k
    assert "0.200 ± 0.000 (n=1)" in table and "| 50% | 50% |" in table


def test_backbone_descriptor_path_with_tiny_preset(tmp_path):
    paths = []
    for k in range(3):
        paths.append(tmp_path / f"{k}.png")
        Image.fromarray(np.random.default_rng(k).integers(0, 255, (40, 60, 3), dtype=np.uint8)).save(paths[-1])
    config = RetrievalConfig(descriptor="backbone", backbone_preset="tiny", image_size=56)
    sims = retrieval_scores(paths, config)
    assert sims.shape == (3, 3) and np.allclose(np.diag(sims), 1.0) and np.allclose(sims, sims.T)
    assert describe(config) == "tiny[untrained]:Llast-meanpool"


def test_oracle_scores_from_depth_and_pose(tmp_path):
    from covis_lightning.sfm.oracle import oracle_scores

    obs = covision_graph(tmp_path, n=3)
    np.save(obs / "saved_dep.npy", np.full((3, 12, 16), 2.0))
    # views 0 and 1 identical, view 2 looks the opposite way
    np.save(obs / "saved_pose.npy", np.array([[0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 180, 0]], float))
    (scene,) = discover_scenes([tmp_path])
    scores = oracle_scores(scene, stride=1)
    assert scores[0, 1] == pytest.approx(1.0) and scores[0, 2] == pytest.approx(0.0)
    assert np.allclose(scores, scores.T)


def test_paper_config_parses():
    from pathlib import Path

    path = Path(__file__).parents[2] / "experiments" / "sfm_gibson20.yaml"
    config, _ = parse_config(["--config", str(path), "--scores", "runs/p"])
    assert config.budget == 0.3 and len(config.scene_filter) == 20 and config.colmap.hfov_deg == 90
    assert config.methods == ["exhaustive", "random", "covggt", "retrieval"]


def test_paper_config_reconstructs_floors_with_colmaps_defaults_but_two():
    """Table S3 scenes are floors (all versions' views); COLMAP defaults except one camera and the FOV prior."""
    from pathlib import Path

    from covis_lightning.data.splits import BENCHMARK_GIBSON_TEST_SCENES

    path = Path(__file__).parents[2] / "experiments" / "sfm_gibson20.yaml"
    config, _ = parse_config(["--config", str(path)])
    assert config.scene_grouping == "floor"
    assert sorted(config.scene_filter) == sorted(f"{s}_floor0" for s in BENCHMARK_GIBSON_TEST_SCENES)
    colmap = config.colmap
    assert (colmap.min_model_size, colmap.min_num_inliers, colmap.camera_model) == (10, 15, "SIMPLE_RADIAL")
    assert (colmap.max_num_features, colmap.max_image_size) == (8192, 3200)
    assert (colmap.camera_mode, colmap.hfov_deg) == ("single", 90)  # the two named departures


def test_floor_grouping_merges_a_floors_graphs_of_every_version(synthetic_root):
    from covis_lightning.sfm.scenes import group_scenes

    graphs = discover_scenes([synthetic_root.gibson_root])
    floors = group_scenes(graphs, "floor")
    assert group_scenes(graphs, "graph") == graphs
    by_name = {s.name: s for s in floors}
    # every graph lands in exactly one floor scene, all of its views with it (the renders all differ)
    for graph in graphs:
        version, floor = graph.name.split("/")
        scene = by_name[f"{version.rsplit('-', 1)[0]}_floor{floor}"]
        for view in graph.image_names:
            assert f"{version}/{floor}/saved_obs/{view}" in scene.image_names
            assert (scene.image_root / f"{version}/{floor}/saved_obs/{view}").is_file()
    assert sum(s.n_images for s in floors) == sum(g.n_images for g in graphs)
    assert len(floors) < len(graphs) and "Synth004_floor1" in by_name and "Synth004_floor0" in by_name
    assert max(s.n_images for s in floors) > max(g.n_images for g in graphs)


def test_floor_grouping_counts_byte_identical_views_once(tmp_path):
    from covis_lightning.sfm.scenes import group_scenes

    covision_graph(tmp_path, scene="Adrian-1", floor="0", n=3)  # view k has colour (20k, 0, 0) in both
    covision_graph(tmp_path, scene="Adrian-2", floor="0", n=4)
    covision_graph(tmp_path, scene="Adrian-1", floor="1", n=2)
    floors = {s.name: s for s in group_scenes(discover_scenes([tmp_path]), "floor")}
    assert floors["Adrian_floor0"].image_names == (
        "Adrian-1/0/saved_obs/best_color_0.png",
        "Adrian-1/0/saved_obs/best_color_1.png",
        "Adrian-1/0/saved_obs/best_color_2.png",
        "Adrian-2/0/saved_obs/best_color_3.png",  # views 0-2 of version 2 repeat version 1's bytes
    )
    assert floors["Adrian_floor1"].n_images == 2


def test_dry_run_prints_the_scene_table_and_exports_photo_folders(synthetic_root, tmp_path, capsys):
    from covis_lightning.sfm.__main__ import main
    from covis_lightning.sfm.scenes import group_scenes

    floors = group_scenes(discover_scenes([synthetic_root.gibson_root]), "floor")
    export = tmp_path / "scenes"
    argv = ["compare", "--scenes", str(synthetic_root.gibson_root), "--out", str(tmp_path / "o"), "--dry-run"]
    assert main([*argv, "--scene-grouping", "floor", "--export-scenes", str(export)]) == 0
    out = capsys.readouterr().out
    counts = [s.n_images for s in floors]
    mean, std, _ = mean_std(counts)
    assert "scene grouping: floor" in out and f"| {len(floors)} scenes, mean +- std | {mean:.1f} +- {std:.1f} |" in out
    for scene in floors:
        assert f"| {scene.name} | {scene.n_images} |" in out
    assert not (tmp_path / "o").exists()  # a dry run reconstructs nothing
    # the exported folders are the same scenes to predict and compare: names, counts, images
    again = discover_scenes(sorted(export.iterdir()))
    assert [(s.name, s.n_images) for s in again] == [(s.name, s.n_images) for s in floors]
    first = again[0]
    assert first.image_names[0] == floors[0].image_names[0].replace("/saved_obs/", "_").replace("/", "_")
    assert (first.image_root / first.image_names[0]).read_bytes() == (
        floors[0].image_root / floors[0].image_names[0]
    ).read_bytes()
    assert main([*argv, "--scene-grouping", "floor", "--export-scenes", str(export)]) == 0  # again: refreshed
    assert [len(list(f.iterdir())) for f in sorted(export.iterdir())] == counts
    with pytest.raises(SystemExit):
        main(["compare", "--scenes", "x", "--out", "y", "--export-scenes", str(export)])  # not without --dry-run
