"""The bad-input corpus: each case is driven the way a user meets it (the CLI ``main([...])`` or the
public API) and must end in ONE clear message naming the input and the problem: never a traceback
from deep inside, never a silently wrong metric. docs/reliability.md lists every case and its message.

Each case function returns the error text; ``CASES`` maps the case id to (function, words the
message must contain). ``test_corpus_messages`` prints the table (pytest -s) for the docs.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from reliability_helpers import tiny_config, write_split, write_yaml

from covis_lightning.analysis.predictions import load_predictions, save_predictions
from covis_lightning.backbone import build_aggregator, load_aggregator_weights, parse_layers
from covis_lightning.backbone.preprocess import load_image
from covis_lightning.cli import main
from covis_lightning.data import CoVisionDataModule

MORE_VIS = Path("temp") / "More_vis"
GRAPHS = {"Synth003-2": "0", "Synth004-2": "0", "Synth003-1": "0"}


# --------------------------------------------------------------------------- helpers
def cli_error(capsys, args: list[str]) -> str:
    """Run ``main(args)``; it must exit with status 2 and print one error line, returned here."""
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    lines = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert lines, "no message"
    assert not any(line.startswith("Traceback") for line in lines), "\n".join(lines)
    errors = [line for line in lines if "error:" in line]
    assert len(errors) == 1, "\n".join(lines)
    return errors[0]


def mini_root(synthetic_root, tmp: Path) -> Path:
    """A writable copy of three small graphs (train: Synth003-2, Synth004-2; val: Synth003-1)."""
    root = tmp / "gvgg"
    for scene in GRAPHS:
        shutil.copytree(Path(synthetic_root.gibson_root) / MORE_VIS / scene, root / MORE_VIS / scene)
    return root


def obs(root: Path, scene: str = "Synth003-2") -> Path:
    return root / MORE_VIS / scene / GRAPHS[scene] / "saved_obs"


def mini_config(synthetic_root, tmp: Path, **sections) -> Path:
    root = mini_root(synthetic_root, tmp)
    split = write_split(tmp / "split.json", train=[("Synth003-2", "0"), ("Synth004-2", "0")], val=[("Synth003-1", "0")])
    config = tiny_config(
        None, tmp, split=split, data={"train_roots": [str(root)]}, trainer={"max_epochs": 1, "limit_train_batches": 1}
    )
    for section, values in sections.items():
        config[section].update(values)
    return write_yaml(tmp / "cfg.yaml", config)


def fit_error(capsys, cfg: Path, *extra: str) -> str:
    return cli_error(capsys, ["fit", "-c", str(cfg), *extra])


def api_error(fn, *args, **kwargs) -> str:
    with pytest.raises(ValueError) as err:
        fn(*args, **kwargs)
    return str(err.value)


# --------------------------------------------------------------------------- config
def case_config_key_typo(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    (ctx.tmp / "typo.yaml").write_text("model:\n  layerz: all\n")
    return fit_error(ctx.capsys, cfg, "-c", str(ctx.tmp / "typo.yaml"))


def case_layers_25_30_on_vggt_1b(ctx):
    return api_error(parse_layers, "25-30", 24)


def case_paper_layers_on_tiny_preset(ctx):
    return fit_error(ctx.capsys, mini_config(ctx.root, ctx.tmp), "--model.layers=14-24")


def case_layers_not_a_range(ctx):
    return fit_error(ctx.capsys, mini_config(ctx.root, ctx.tmp), "--model.layers=late")


def case_zero_shot_with_fit(ctx):
    return fit_error(ctx.capsys, mini_config(ctx.root, ctx.tmp), "--model.head=zero_shot")


def case_single_head_with_many_layers(ctx):
    return fit_error(ctx.capsys, mini_config(ctx.root, ctx.tmp), "--model.head=single")


def case_missing_config_file(ctx):
    return fit_error(ctx.capsys, mini_config(ctx.root, ctx.tmp), "-c", str(ctx.tmp / "nope.yaml"))


# --------------------------------------------------------------------------- checkpoints
def case_checkpoint_of_another_head(ctx):
    run = ctx.trained
    return cli_error(
        ctx.capsys, ["validate", "-c", str(run.cfg), "--ckpt_path", str(run.ckpt), "--model.head=standard"]
    )


def case_truncated_checkpoint(ctx):
    run = ctx.trained
    broken = ctx.tmp / "half.ckpt"
    data = run.ckpt.read_bytes()
    broken.write_bytes(data[: len(data) // 2])
    return cli_error(ctx.capsys, ["validate", "-c", str(run.cfg), "--ckpt_path", str(broken)])


def case_missing_checkpoint(ctx):
    run = ctx.trained
    return cli_error(ctx.capsys, ["validate", "-c", str(run.cfg), "--ckpt_path", str(ctx.tmp / "none.ckpt")])


def case_weights_for_another_preset(ctx):
    source = build_aggregator("tiny-dinov2")
    path = ctx.tmp / "other.pt"
    torch.save({"model": {f"aggregator.{k}": v for k, v in source.state_dict().items()}}, path)
    return api_error(load_aggregator_weights, build_aggregator("tiny"), path)


# --------------------------------------------------------------------------- data
def case_empty_val_split(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    write_split(ctx.tmp / "split.json", train=[("Synth003-2", "0")], val=[])
    return fit_error(ctx.capsys, cfg)


def case_split_names_unknown_graph(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    write_split(ctx.tmp / "split.json", train=[("Synth003-2", "0"), ("Nowhere-1", "0")], val=[("Synth003-1", "0")])
    return fit_error(ctx.capsys, cfg)


def case_split_file_not_json(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    (ctx.tmp / "split.json").write_text("{ train: oops")
    return fit_error(ctx.capsys, cfg)


def case_missing_data_root(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    return fit_error(ctx.capsys, cfg, f"--data.train_roots=[{ctx.tmp / 'no_such_root'}]")


def case_csv_conflicting_duplicate_pair(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    csv = obs(ctx.tmp / "gvgg") / "GroundTruth.csv"
    rows = csv.read_text().splitlines()
    first = rows[1].split(",")
    rows.append(",".join([first[0], first[1], "0" if first[2].strip() == "1" else "1"]))
    csv.write_text("\n".join(rows) + "\n")
    return fit_error(ctx.capsys, cfg)


def case_nan_in_rel_mat(ctx):
    """Documented policy: a rel_mat.npy with NaN is ignored with ONE warning naming it (strength falls
    back to the label); labels, and so every metric, come from GroundTruth.csv and stay right."""
    root = mini_root(ctx.root, ctx.tmp)
    path = obs(root) / "rel_mat.npy"
    rel = np.load(path).astype(np.float32)
    rel.flat[1] = np.nan
    np.save(path, rel)
    split = write_split(ctx.tmp / "split.json", train=[("Synth003-2", "0")], val=[("Synth003-1", "0")])
    dm = CoVisionDataModule(train_roots=[str(root)], split_file=str(split), image_size=28, cache_dir=str(ctx.tmp / "c"))
    with ctx.caplog.at_level("WARNING"):
        dm.setup("fit")
    graph = dm.graphs["train"][0]
    assert graph.strength is None and len(graph.labels) == 6
    warnings = [r.getMessage() for r in ctx.caplog.records if "rel_mat.npy" in r.getMessage()]
    assert len(warnings) == 1
    return "warning: " + warnings[0]


def case_symlink_loop_in_data_root(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    loop = ctx.tmp / "gvgg" / MORE_VIS / "Loop-1"
    os.symlink(loop, loop)  # Loop-1 -> itself
    return fit_error(ctx.capsys, cfg)


def case_graph_with_one_image(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    folder = obs(ctx.tmp / "gvgg")
    for extra in sorted(folder.glob("best_color_*.png"))[1:]:
        extra.unlink()
    return fit_error(ctx.capsys, cfg)


def case_predict_folder_with_one_image(ctx):
    run = ctx.trained
    folder = ctx.tmp / "photos"
    folder.mkdir()
    shutil.copy(next(obs(mini_root(ctx.root, ctx.tmp)).glob("best_color_0.png")), folder / "only.png")
    return cli_error(
        ctx.capsys,
        [
            "predict",
            "-c",
            str(run.cfg),
            "--ckpt_path",
            str(run.ckpt),
            f"--data.predict_folder={folder}",
            f"--model.predict_dir={ctx.tmp / 'out'}",
        ],
    )


# --------------------------------------------------------------------------- images
def case_corrupt_image(ctx):
    path = ctx.tmp / "broken.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\nthis is not an image")
    return api_error(load_image, path)


def case_corrupt_image_in_dataset(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    (obs(ctx.tmp / "gvgg") / "best_color_1.png").write_bytes(b"not a png")
    return fit_error(ctx.capsys, cfg)


# --------------------------------------------------------------------------- outputs read back
def case_truncated_predictions_file(ctx):
    path = ctx.tmp / "val" / "predictions.npz"
    save_predictions(
        path,
        probs=np.array([0.2, 0.8], np.float32),
        labels=np.array([0, 1], np.float32),
        graph=np.array([0, 0]),
        view_i=np.array([0, 0]),
        view_j=np.array([1, 2]),
        graph_names={0: "G/0"},
    )
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return api_error(load_predictions, path)


# id -> (case, words the one message must contain; "{tmp}" is replaced by the case's folder)
CASES = {
    "config key typo (model.layerz)": (case_config_key_typo, ["layerz"]),
    'layer range "25-30" on the 24-layer VGGT': (case_layers_25_30_on_vggt_1b, ["25-30", "24"]),
    'layer range "14-24" on the 4-layer tiny preset': (
        case_paper_layers_on_tiny_preset,
        ["model.layers", "14-24", "4"],
    ),
    'layer spec "late"': (case_layers_not_a_range, ["model.layers", "late"]),
    "zero-shot head with fit": (case_zero_shot_with_fit, ["zero_shot", "fit"]),
    "single-layer head over 4 layers": (case_single_head_with_many_layers, ["single", "model.layers"]),
    "missing config file": (case_missing_config_file, ["nope.yaml"]),
    "checkpoint of another head type": (case_checkpoint_of_another_head, ["model.head", "moe", "standard"]),
    "truncated checkpoint": (case_truncated_checkpoint, ["half.ckpt", "not a readable checkpoint"]),
    "checkpoint path that does not exist": (case_missing_checkpoint, ["none.ckpt", "no such"]),
    "weights of another preset": (case_weights_for_another_preset, ["other.pt", "do not fit"]),
    "empty val split": (case_empty_val_split, ["val", "empty"]),
    "split naming a graph not in the root": (case_split_names_unknown_graph, ["Nowhere-1/0", "split.json"]),
    "split file that is not JSON": (case_split_file_not_json, ["split.json", "JSON"]),
    "data root that does not exist": (case_missing_data_root, ["no_such_root"]),
    "GroundTruth.csv with a conflicting duplicate pair": (
        case_csv_conflicting_duplicate_pair,
        ["GroundTruth.csv", "conflicting"],
    ),
    "NaN in rel_mat.npy (warn + ignore policy)": (case_nan_in_rel_mat, ["rel_mat.npy", "ignoring"]),
    "symbolic-link loop in the data root": (case_symlink_loop_in_data_root, ["Loop-1", "symbolic-link loop"]),
    "graph folder with one image": (case_graph_with_one_image, ["saved_obs", "2 views"]),
    "predict folder with one image": (case_predict_folder_with_one_image, ["photos"]),
    "corrupt image file": (case_corrupt_image, ["broken.png"]),
    "corrupt image inside a graph": (case_corrupt_image_in_dataset, ["best_color_1.png"]),
    "truncated predictions.npz": (case_truncated_predictions_file, ["predictions.npz", "not a readable"]),
}


class _Ctx:
    def __init__(self, root, tmp, capsys, trained, caplog):
        self.root, self.tmp, self.capsys, self.trained, self.caplog = root, tmp, capsys, trained, caplog


@pytest.mark.parametrize("case_id", list(CASES))
def test_bad_input_gives_one_clear_message(case_id, synthetic_root, trained_run, tmp_path, capsys, caplog, work):
    case, words = CASES[case_id]
    message = case(_Ctx(synthetic_root, tmp_path, capsys, trained_run, caplog))
    assert "Traceback" not in message and 'File "' not in message, message
    for word in words:
        assert word in message, f"{case_id}: {word!r} not in: {message}"
    print(f"\nCORPUS | {case_id} | {message.strip().splitlines()[0]}")


def test_consistent_duplicate_rows_are_counted_once(synthetic_root, tmp_path):
    """A GroundTruth.csv that repeats a pair with the same label must not count it twice."""
    root = mini_root(synthetic_root, tmp_path)
    csv = obs(root) / "GroundTruth.csv"
    rows = csv.read_text().splitlines()
    csv.write_text("\n".join(rows + rows[1:4]) + "\n")
    split = write_split(tmp_path / "split.json", train=[("Synth003-2", "0")], val=[("Synth003-1", "0")])
    dm = CoVisionDataModule(
        train_roots=[str(root)], split_file=str(split), image_size=28, cache_dir=str(tmp_path / "c")
    )
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 6  # 4 views -> 6 pairs, duplicates merged
