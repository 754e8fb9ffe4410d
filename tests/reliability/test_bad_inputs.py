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
from run_helpers import REPO, DiskFillsUp, cli_error, tiny_config, write_split, write_yaml

from covis_lightning.analysis.predictions import load_predictions, save_predictions
from covis_lightning.backbone import build_aggregator, load_aggregator_weights, parse_layers
from covis_lightning.backbone.preprocess import load_image
from covis_lightning.cli import main
from covis_lightning.data import CoVisionDataModule

MORE_VIS = Path("temp") / "More_vis"
GRAPHS = {"Synth003-2": "0", "Synth004-2": "0", "Synth003-1": "0"}


# --------------------------------------------------------------------------- helpers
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


def mini_fit_error(ctx, *extra: str) -> str:
    """The one error line of ``fit`` on a fresh small config (``mini_config``) with ``extra`` arguments."""
    return fit_error(ctx.capsys, mini_config(ctx.root, ctx.tmp), *extra)


def fit_with(*extra: str):
    """The case of a setting refused on the command line: ``fit`` of the small config with ``extra``."""
    return lambda ctx: mini_fit_error(ctx, *extra)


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


def case_missing_config_file(ctx):
    return mini_fit_error(ctx, "-c", str(ctx.tmp / "nope.yaml"))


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


def case_empty_checkpoint(ctx):
    run = ctx.trained
    (ctx.tmp / "empty.ckpt").write_bytes(b"")
    return cli_error(ctx.capsys, ["validate", "-c", str(run.cfg), "--ckpt_path", str(ctx.tmp / "empty.ckpt")])


def case_missing_checkpoint(ctx):
    run = ctx.trained
    return cli_error(ctx.capsys, ["validate", "-c", str(run.cfg), "--ckpt_path", str(ctx.tmp / "none.ckpt")])


def case_zero_byte_last_ckpt_with_ckpt_path_last(ctx):
    """A 0-byte last.ckpt (a copy killed mid-way): an error naming it, never a silent fresh start."""
    cfg = mini_config(ctx.root, ctx.tmp)
    folder = ctx.tmp / "runs" / "r" / "version_0" / "checkpoints"
    folder.mkdir(parents=True)
    (folder / "last.ckpt").write_bytes(b"")
    return fit_error(ctx.capsys, cfg, "--ckpt_path", "last")


def case_last_ckpt_is_a_folder(ctx):
    """A folder where last.ckpt should be (a sharded save, a mistake): an error, not "starting from scratch"."""
    cfg = mini_config(ctx.root, ctx.tmp)
    (ctx.tmp / "runs" / "r" / "version_0" / "checkpoints" / "last.ckpt").mkdir(parents=True)
    return fit_error(ctx.capsys, cfg, "--ckpt_path", "last")


def case_fit_from_an_exported_head_checkpoint(ctx):
    """A bank's exported head checkpoint holds weights only: fit refuses it in one line, before any run folder."""
    cfg = mini_config(ctx.root, ctx.tmp, model={"bank": {"a": {"layers": "1-2"}}})
    main(["fit", "-c", str(cfg)])
    exported = ctx.tmp / "runs" / "r" / "version_0" / "checkpoints" / "heads" / "a" / "best.ckpt"
    assert exported.is_file()
    single = mini_config(ctx.root, ctx.tmp / "single", model={"layers": "1-2"})
    message = fit_error(ctx.capsys, single, "--ckpt_path", str(exported))
    assert not (ctx.tmp / "single" / "runs").exists()  # no half run folder (config only) left behind
    return message


def _init_head_error(ctx, path: Path, *extra: str) -> str:
    """fit from a weights file (model.init_head_from): the error line; no run folder is created."""
    runs = ctx.tmp / "runs"
    message = cli_error(
        ctx.capsys,
        ["fit", "-c", str(ctx.trained.cfg), f"--trainer.logger.init_args.save_dir={runs}"]
        + ["--model.init_head_from", str(path), *extra],
    )
    assert not runs.exists()  # refused before the weights load and the run folder
    return message


def case_init_head_from_a_missing_file(ctx):
    return _init_head_error(ctx, ctx.tmp / "gone.ckpt")


def case_init_head_from_a_truncated_file(ctx):
    broken = ctx.tmp / "half.ckpt"
    data = ctx.trained.ckpt.read_bytes()
    broken.write_bytes(data[: len(data) // 2])
    return _init_head_error(ctx, broken)


def case_init_head_from_another_head(ctx):
    return _init_head_error(ctx, ctx.trained.ckpt, "--model.proj_dim=8")


def case_init_head_from_other_backbone_weights(ctx):
    """The fingerprint is known once the backbone is built: refused when the fit starts, one line."""
    ckpt = torch.load(ctx.trained.ckpt, weights_only=True)
    ckpt["covis_frozen_backbone"]["weights_fingerprint"] = "sha256:0000"
    torch.save(ckpt, ctx.tmp / "other_backbone.ckpt")
    return cli_error(
        ctx.capsys,
        ["fit", "-c", str(ctx.trained.cfg), f"--trainer.logger.init_args.save_dir={ctx.tmp / 'runs'}"]
        + ["--model.init_head_from", str(ctx.tmp / "other_backbone.ckpt")],
    )


def _lock_folder(ctx, pid: int) -> Path:
    """A fixed logger version (one explicit run folder) whose fit.lock names process ``pid`` on this host."""
    import json
    import socket

    folder = ctx.tmp / "runs" / "r" / "fixed"
    folder.mkdir(parents=True)
    (folder / "fit.lock").write_text(json.dumps({"pid": pid, "host": socket.gethostname(), "started": "earlier"}))
    return folder


def case_second_fit_into_a_run_folder_in_use(ctx):
    """Two fits into one explicit run folder at once: the second is refused, naming the first (pid, host)."""
    import socket
    import subprocess

    other = subprocess.Popen(["sleep", "60"])  # a live process: the first fit, still running
    try:
        folder = _lock_folder(ctx, other.pid)
        message = mini_fit_error(ctx, "--trainer.logger.init_args.version=fixed")
    finally:
        other.kill()
        other.wait()
    assert f"pid {other.pid} on host {socket.gethostname()}" in message
    assert sorted(p.name for p in folder.iterdir()) == ["fit.lock"]  # nothing of the second run written there
    return message


def case_stale_lock_of_a_killed_fit(ctx):
    """Documented policy: a lock whose process is gone (a killed fit) is taken over with ONE warning."""
    import subprocess

    gone = subprocess.Popen(["true"])
    gone.wait()
    folder = _lock_folder(ctx, gone.pid)
    with ctx.caplog.at_level("WARNING"):
        main(["fit", "-c", str(mini_config(ctx.root, ctx.tmp)), "--trainer.logger.init_args.version=fixed"])
    assert (folder / "checkpoints" / "last.ckpt").is_file() and not (folder / "fit.lock").exists()
    warnings = [r.getMessage() for r in ctx.caplog.records if "stale lock" in r.getMessage()]
    assert len(warnings) == 1
    return "warning: " + warnings[0]


def case_leftovers_of_a_killed_save(ctx):
    """Documented policy: a killed save's .last.ckpt.partial / .*.tmp in the folder a fit resumes from are
    removed at that start, with ONE warning naming them."""
    cfg = mini_config(ctx.root, ctx.tmp)
    main(["fit", "-c", str(cfg)])
    folder = ctx.tmp / "runs" / "r" / "version_0" / "checkpoints"
    (folder / ".last.ckpt.partial").write_bytes(b"x" * 1000)
    (folder / ".best-epoch000.ckpt.k2j4.tmp").write_bytes(b"")
    with ctx.caplog.at_level("WARNING"):
        main(["fit", "-c", str(cfg), "--ckpt_path", "last", "--trainer.max_epochs=2"])
    assert sorted(p.name for p in folder.iterdir() if p.name.startswith(".")) == []
    warnings = [r.getMessage() for r in ctx.caplog.records if "leftover" in r.getMessage()]
    assert len(warnings) == 1
    return "warning: " + warnings[0]


def case_run_folder_blocked_by_a_file(ctx):
    """A FILE where the logger's run folder goes (or a read-only one): one line naming the path."""
    cfg = mini_config(ctx.root, ctx.tmp)
    (ctx.tmp / "runs").write_text("not a folder")
    return fit_error(ctx.capsys, cfg)


def _edited_checkpoint(ctx, name: str, edit) -> Path:
    ckpt = torch.load(ctx.trained.ckpt, weights_only=True)
    edit(ckpt)
    path = ctx.tmp / name
    torch.save(ckpt, path)
    return path


def _validate_error(ctx, ckpt: Path, *extra: str) -> str:
    return cli_error(ctx.capsys, ["validate", "-c", str(ctx.trained.cfg), "--ckpt_path", str(ckpt), *extra])


def case_checkpoint_without_lightning_metadata(ctx):
    path = _edited_checkpoint(ctx, "bare.ckpt", lambda c: c.pop("pytorch-lightning_version"))
    return _validate_error(ctx, path)


def case_checkpoint_with_wrong_shapes(ctx):
    def shrink(ckpt):
        key = next(k for k in ckpt["state_dict"] if k.startswith("head.") and ckpt["state_dict"][k].ndim == 2)
        ckpt["state_dict"][key] = ckpt["state_dict"][key][:, :3].clone()

    return _validate_error(ctx, _edited_checkpoint(ctx, "shapes.ckpt", shrink))


def _first_head_matrix(ckpt) -> str:
    return next(k for k in ckpt["state_dict"] if k.startswith("head.") and ckpt["state_dict"][k].ndim == 2)


def case_checkpoint_hyper_parameters_a_list(ctx):
    path = _edited_checkpoint(ctx, "list_hp.ckpt", lambda c: c.update(hyper_parameters=["lr", 0.1]))
    return _validate_error(ctx, path)


def case_checkpoint_with_nan_weights(ctx):
    def poison(ckpt):
        key = _first_head_matrix(ckpt)
        ckpt["state_dict"][key] = ckpt["state_dict"][key].clone().fill_(float("nan"))

    return _validate_error(ctx, _edited_checkpoint(ctx, "nan.ckpt", poison))


def case_checkpoint_whose_outputs_overflow(ctx):
    def scale(ckpt):
        key = _first_head_matrix(ckpt)
        ckpt["state_dict"][key] = ckpt["state_dict"][key] * 3e38

    path = _edited_checkpoint(ctx, "overflow.ckpt", scale)
    return cli_error(
        ctx.capsys,
        ["predict", "-c", str(ctx.trained.cfg), "--ckpt_path", str(path), f"--model.predict_dir={ctx.tmp / 'out'}"],
    )


def case_checkpoint_of_other_backbone_weights(ctx):
    weights = ctx.tmp / "tiny_other.pt"
    torch.save(build_aggregator("tiny").state_dict(), weights)  # not the seeded random backbone it trained on
    return _validate_error(ctx, ctx.trained.ckpt, f"--model.weights={weights}")


def case_checkpoint_at_other_image_size(ctx):
    return _validate_error(ctx, ctx.trained.ckpt, "--data.image_size=42")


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
    split = write_split(ctx.tmp / "split.json", train=[("Synth003-2", "0")], val=[("Synth004-2", "0")])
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


def _edit_split(ctx, **changes) -> Path:
    import json

    cfg = mini_config(ctx.root, ctx.tmp)
    path = ctx.tmp / "split.json"
    raw = json.loads(path.read_text())
    raw.update(changes)
    path.write_text(json.dumps(raw))
    return cfg


def case_split_unknown_key(ctx):
    cfg = _edit_split(ctx, Test=[{"scene_version": "Synth004-2", "split_id": "0"}])
    return fit_error(ctx.capsys, cfg)


def case_split_graph_listed_twice(ctx):
    graph = {"scene_version": "Synth004-2", "split_id": "0"}
    cfg = _edit_split(ctx, train=[graph, {"scene_version": "Synth003-2", "split_id": "0"}, graph])
    return fit_error(ctx.capsys, cfg)


def case_split_base_scene_in_train_and_val(ctx):
    # the corpus split trains Synth003-2 and validates Synth003-1: a leak unless explicitly allowed
    return mini_fit_error(ctx, "--data.allow_scene_overlap=false")


def case_split_info_not_a_dict(ctx):
    return fit_error(ctx.capsys, _edit_split(ctx, info="gibson"))


def case_nan_in_saved_pose(ctx):
    """Documented policy: NaN / inf depth or pose -> overlap unknown (nan), ONE warning naming the folder."""
    root = mini_root(ctx.root, ctx.tmp)
    pose = np.load(obs(root) / "saved_pose.npy")
    pose[0, 0] = np.nan
    np.save(obs(root) / "saved_pose.npy", pose)
    split = write_split(ctx.tmp / "split.json", train=[("Synth003-2", "0")], val=[("Synth004-2", "0")])
    dm = CoVisionDataModule(train_roots=[str(root)], split_file=str(split), image_size=28, cache_dir=str(ctx.tmp / "c"))
    with ctx.caplog.at_level("WARNING"):
        dm.setup("fit")
    item = dm.datasets["train"][0]
    assert dm.graphs["train"][0].fractions is None and np.isnan(float(item["overlap"]))
    warnings = [r.getMessage() for r in ctx.caplog.records if "saved_pose.npy" in r.getMessage()]
    assert len(warnings) == 1
    return "warning: " + warnings[0]


def case_csv_not_utf8(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    csv = obs(ctx.tmp / "gvgg") / "GroundTruth.csv"
    csv.write_bytes(csv.read_bytes() + b"caf\xe9,x,1\n")
    return fit_error(ctx.capsys, cfg)


def case_csv_row_of_another_scene(ctx):
    """Rows are matched to views by basename: a row naming another scene's images must not pass."""
    cfg = mini_config(ctx.root, ctx.tmp)
    csv = obs(ctx.tmp / "gvgg") / "GroundTruth.csv"
    lines = csv.read_text().splitlines()
    lines[3] = lines[3].replace("/Synth003-2/", "/Synth004-2/")
    csv.write_text("\n".join(lines) + "\n")
    return fit_error(ctx.capsys, cfg)


def case_headline_command_without_dataset(ctx):
    """A fresh install, no data: the missing root is named before any weights are fetched."""
    import huggingface_hub

    def no_download(*args, **kwargs):
        raise AssertionError("weights were fetched before the dataset root was checked")

    ctx.monkeypatch.setattr(huggingface_hub, "hf_hub_download", no_download)
    ctx.monkeypatch.delenv("COVIS_GIBSON_ROOT", raising=False)
    ctx.monkeypatch.chdir(ctx.tmp)
    return fit_error(ctx.capsys, REPO / "experiments" / "pairwise_gibson.yaml")


# --------------------------------------------------------------------------- weights
def case_hub_weights_offline(ctx):
    """HF_HUB_OFFLINE (as the client reads it at import) and an empty hub cache: no network, said so."""
    import huggingface_hub.constants

    ctx.monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    ctx.monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(ctx.tmp / "hf_cache"))
    return mini_fit_error(ctx, "--model.weights=facebook/VGGT-1B")


def _tiny_weights(ctx, name: str) -> Path:
    source = build_aggregator("tiny")
    path = ctx.tmp / name
    torch.save(source.state_dict(), path)
    return path


def case_missing_weights_file(ctx):
    return mini_fit_error(ctx, f"--model.weights={ctx.tmp / 'none.pt'}")


def case_zero_byte_weights_file(ctx):
    (ctx.tmp / "empty.pt").write_bytes(b"")
    return mini_fit_error(ctx, f"--model.weights={ctx.tmp / 'empty.pt'}")


def case_truncated_weights_file(ctx):
    path = _tiny_weights(ctx, "cut.pt")
    path.write_bytes(path.read_bytes()[:1000])
    return mini_fit_error(ctx, f"--model.weights={path}")


# --------------------------------------------------------------------------- outputs / folders
def case_predict_dir_is_a_file(ctx):
    run = ctx.trained
    (ctx.tmp / "out.txt").write_text("a file")
    return cli_error(
        ctx.capsys,
        ["predict", "-c", str(run.cfg), "--ckpt_path", str(run.ckpt), f"--model.predict_dir={ctx.tmp / 'out.txt'}"],
    )


def case_disk_full(ctx):
    """ENOSPC while the run writes (here its first file, the dataset index cache): one line naming the path."""
    import errno

    import covis_lightning.io as cio

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    ctx.monkeypatch.setattr(cio.os, "fsync", full)
    return mini_fit_error(ctx)


BANK_OF_THREE = {"a": {"layers": "1-2"}, "b": {"layers": "3-4", "head": "standard"}, "c": {"layers": "4"}}


def case_disk_full_in_a_bank_export(ctx):
    """ENOSPC while a 3-head bank exports epoch 1's head checkpoints (in head b): one line naming the
    user's file (not the staging copy), and the previous complete set stays: every head at epoch 0."""
    import covis_lightning.io as cio

    cfg = mini_config(ctx.root, ctx.tmp, model={"bank": BANK_OF_THREE}, trainer={"max_epochs": 2})
    ctx.monkeypatch.setattr(cio, "open", DiskFillsUp("b/last.ckpt", nth=2), raising=False)
    message = fit_error(ctx.capsys, cfg)
    heads = ctx.tmp / "runs" / "r" / "version_0" / "checkpoints" / "heads"
    steps = {
        name: torch.load(heads / name / kind, weights_only=True)["global_step"]
        for name in BANK_OF_THREE
        for kind in ("last.ckpt", "best.ckpt")
    }
    assert set(steps.values()) == {1}, steps  # epoch 0 (1 step) for every head, both files
    assert sorted(p.name for p in heads.parent.iterdir() if p.name.startswith(".")) == []  # no staging left
    return message


# --------------------------------------------------------------------------- images
def case_corrupt_image(ctx):
    path = ctx.tmp / "broken.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\nthis is not an image")
    return api_error(load_image, path)


def case_corrupt_image_in_dataset(ctx):
    cfg = mini_config(ctx.root, ctx.tmp)
    (obs(ctx.tmp / "gvgg") / "best_color_1.png").write_bytes(b"not a png")
    return fit_error(ctx.capsys, cfg)


def case_decompression_bomb_png(ctx):
    from PIL import Image

    path = ctx.tmp / "bomb.png"
    Image.new("L", (64, 64)).save(path)
    ctx.monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)  # 4096 px > 2 x 1000: a "bomb" at this limit
    return api_error(load_image, path)


def case_truncated_image_under_workers(ctx):
    """The header reads fine (indexing passes); decoding fails inside a DataLoader worker process."""
    cfg = mini_config(ctx.root, ctx.tmp)
    image = obs(ctx.tmp / "gvgg") / "best_color_1.png"
    image.write_bytes(image.read_bytes()[:120])
    return fit_error(ctx.capsys, cfg, "--data.num_workers=2")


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
        fit_with("--model.layers=14-24"),
        ["model.layers", "14-24", "4"],
    ),
    'layer spec "late"': (fit_with("--model.layers=late"), ["model.layers", "late"]),
    "zero-shot head with fit": (fit_with("--model.head=zero_shot"), ["zero_shot", "fit"]),
    "single-layer head over 4 layers": (fit_with("--model.head=single"), ["single", "model.layers"]),
    "missing config file": (case_missing_config_file, ["nope.yaml"]),
    "checkpoint of another head type": (case_checkpoint_of_another_head, ["model.head", "moe", "standard"]),
    "truncated checkpoint": (case_truncated_checkpoint, ["half.ckpt", "not a readable checkpoint"]),
    "checkpoint path that does not exist": (case_missing_checkpoint, ["none.ckpt", "no such"]),
    "a folder where last.ckpt should be, with --ckpt_path last": (
        case_last_ckpt_is_a_folder,
        ["--ckpt_path last", "last.ckpt is a folder, not a checkpoint file", "drop --ckpt_path"],
    ),
    "fit --ckpt_path <a bank's exported head checkpoint>": (
        case_fit_from_an_exported_head_checkpoint,
        ["heads/a/best.ckpt", "exported bank head checkpoint", "no optimizer", "--model.init_head_from", "validate"],
    ),
    "model.init_head_from: a missing file": (
        case_init_head_from_a_missing_file,
        ["model.init_head_from", "gone.ckpt", "no such checkpoint file"],
    ),
    "model.init_head_from: a truncated file": (
        case_init_head_from_a_truncated_file,
        ["model.init_head_from", "half.ckpt", "not a readable checkpoint"],
    ),
    "model.init_head_from: a head of other settings": (
        case_init_head_from_another_head,
        ["model.init_head_from", "last.ckpt", "model.proj_dim=16 there, 8 here"],
    ),
    "model.init_head_from: a head trained on other backbone weights": (
        case_init_head_from_other_backbone_weights,
        ["model.init_head_from", "other_backbone.ckpt", "sha256:0000", "allow_backbone_mismatch"],
    ),
    "second fit into a run folder in use (fixed logger version)": (
        case_second_fit_into_a_run_folder_in_use,
        ["run folder", "runs/r/fixed is in use by another fit", "fit.lock"],
    ),
    "stale fit.lock of a killed fit (warn + take over policy)": (
        case_stale_lock_of_a_killed_fit,
        ["taking over the stale lock", "fit.lock", "no longer running"],
    ),
    "leftovers of a killed save where --ckpt_path last resumes (warn + remove policy)": (
        case_leftovers_of_a_killed_save,
        ["removed 2 leftover(s)", ".last.ckpt.partial", ".best-epoch000.ckpt.k2j4.tmp"],
    ),
    "a file where the run folder goes": (case_run_folder_blocked_by_a_file, ["cannot use", "runs", "Not a directory"]),
    "0-byte checkpoint file": (case_empty_checkpoint, ["empty.ckpt", "not a readable checkpoint (empty file)"]),
    "weights of another preset": (case_weights_for_another_preset, ["other.pt", "do not fit"]),
    "head checkpoint without Lightning metadata": (
        case_checkpoint_without_lightning_metadata,
        ["bare.ckpt", "not a Lightning checkpoint", "pytorch-lightning_version"],
    ),
    "head checkpoint with tensors of other shapes": (
        case_checkpoint_with_wrong_shapes,
        ["shapes.ckpt", "does not fit the model", "shape mismatches"],
    ),
    "head checkpoint whose hyper_parameters is a list": (
        case_checkpoint_hyper_parameters_a_list,
        ["list_hp.ckpt", "'hyper_parameters' is a list, not a mapping"],
    ),
    "head checkpoint with NaN weights (validate; likewise test, predict, fit)": (
        case_checkpoint_with_nan_weights,
        ["nan.ckpt", "tensor head.", "holds NaN", "nothing was evaluated or written"],
    ),
    "head checkpoint whose outputs overflow to inf/NaN (predict; likewise validate, test)": (
        case_checkpoint_whose_outputs_overflow,
        ["overflow.ckpt", "non-finite scores", "first non-finite tensor: output of bank.heads.main.head", "nothing"],
    ),
    "head checkpoint on other backbone weights": (
        case_checkpoint_of_other_backbone_weights,
        ["last.ckpt", "random:tiny:seed0", "sha256:", "allow_backbone_mismatch"],
    ),
    "head checkpoint at another image_size": (
        case_checkpoint_at_other_image_size,
        ["last.ckpt", "image_size 28 (trained) vs 42", "allow_backbone_mismatch"],
    ),
    "0-byte last.ckpt with --ckpt_path last": (
        case_zero_byte_last_ckpt_with_ckpt_path_last,
        ["last.ckpt", "not a readable checkpoint (empty file", "0 bytes", "drop --ckpt_path"],
    ),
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
    'split key "Test" (unknown)': (case_split_unknown_key, ["split.json", "unknown key 'Test'", "did you mean 'test'"]),
    "split listing a graph twice": (case_split_graph_listed_twice, ["split.json", "Synth004-2/0", "twice"]),
    "same base scene in train and val": (
        case_split_base_scene_in_train_and_val,
        ["Synth003", "Synth003-1/0", "allow_scene_overlap"],
    ),
    'split "info" that is not an object': (case_split_info_not_a_dict, ["split.json", "'info' must be an object"]),
    "NaN in saved_pose.npy (warn + unknown overlap)": (case_nan_in_saved_pose, ["saved_pose.npy", "unknown"]),
    "GroundTruth.csv row naming another scene's images": (
        case_csv_row_of_another_scene,
        ["GroundTruth.csv line 4", "Synth004-2/0", "not of this graph Synth003-2/0"],
    ),
    "GroundTruth.csv that is not UTF-8": (case_csv_not_utf8, ["GroundTruth.csv", "not UTF-8"]),
    "image_size not a multiple of the patch size": (
        fit_with("--data.image_size=30"),
        ["data.image_size=30", "patch size 14", "28 or 42"],
    ),
    "batch_size 0": (fit_with("--data.batch_size=0"), ["data.batch_size", ">= 1", "0"]),
    "overlap_stride 0": (fit_with("--data.overlap_stride=0"), ["data.overlap_stride", ">= 1"]),
    "headline command, no dataset": (
        case_headline_command_without_dataset,
        ["dataset root", "data/covision/gvgg", "matches no folder", "relative to"],
    ),
    "hub weights with HF_HUB_OFFLINE and an empty cache": (
        case_hub_weights_offline,
        ["facebook/VGGT-1B", "no network", "model.weights", "COVIS_VGGT_WEIGHTS"],
    ),
    "weights file that does not exist": (case_missing_weights_file, ["none.pt", "not found"]),
    "zero-byte weights file": (case_zero_byte_weights_file, ["empty.pt", "0 bytes"]),
    "truncated weights file": (case_truncated_weights_file, ["cut.pt", "not a readable torch file"]),
    "predict_dir that is a file": (case_predict_dir_is_a_file, ["out.txt", "is a file"]),
    "disk full while writing": (case_disk_full, ["cannot write", "/cache/index-", "No space left on device"]),
    "disk full while a 3-head bank exports its head checkpoints": (
        case_disk_full_in_a_bank_export,
        ["cannot write", "checkpoints/heads/b/last.ckpt: No space left on device"],
    ),
    "decompression-bomb PNG": (case_decompression_bomb_png, ["bomb.png", "refused"]),
    "truncated image under num_workers=2": (case_truncated_image_under_workers, ["best_color_1.png", "truncated"]),
}


# --------------------------------------------------------------------------- settings with no meaningful run
# Each is refused with one line naming the key (the rule lives beside the setting: HeadSpec.check,
# check_optimizer_settings, check_checkpoint_settings, training/settings.py). "yaml:" values are
# written in a config file (YAML's .nan; the command line's "nan" is jsonargparse's parser error).
MEANINGLESS_SETTINGS = [
    ("model.num_queries", "0", "an integer >= 1"),
    ("model.proj_dim", "0", "an integer >= 1"),
    ("model.summary_heads", "0", "an integer >= 1"),
    ("model.summary_heads", "3", "must be divisible by model.summary_heads=3"),
    ("model.lr", "-0.01", "a finite number > 0"),
    ("model.lr", "yaml:.nan", "a finite number > 0, got nan"),
    ("model.lr", "0", "a finite number > 0"),
    ("model.weight_decay", "-1", "a finite number >= 0"),
    ("model.plateau_factor", "2", "> 0 and < 1"),
    ("model.plateau_patience", "-1", "an integer >= 0"),
    ("model.regression_weight", "yaml:.inf", "a finite number >= 0, got inf"),
    ("model.bank", "yaml:{a: {}, b: {num_queries: 0}}", "model.bank.b.num_queries must be an integer >= 1"),
    ("model.bank", "yaml:{1: {}, 01: {}}", "model.bank key 1: a head name must be a string"),
    ("model.bank", 'yaml:{"a\\n": {}}', "a head name must be letters"),
    ("trainer.max_epochs", "-5", "an integer >= -1"),
    ("trainer.max_steps", "-5", "an integer >= -1"),
    ("trainer.min_epochs", "-3", "an integer >= 0"),
    ("trainer.accumulate_grad_batches", "0", "an integer >= 1"),
    ("trainer.check_val_every_n_epoch", "0", "an integer >= 1"),
    ("trainer.val_check_interval", "0", "> 0"),
    ("trainer.limit_train_batches", "-1", "an integer >= 0"),
    ("trainer.limit_val_batches", "1.5", "a fraction in [0, 1] (or an integer count)"),
    ("trainer.log_every_n_steps", "-1", "an integer >= 0"),
    ("trainer.gradient_clip_val", "-1", "a finite number >= 0"),
    ("checkpoint.every_n_train_steps", "-1", "an integer >= 0 (0 = off)"),
    ("checkpoint.every_n_epochs", "-1", "an integer >= 0 (0 = off)"),
    ("checkpoint.save_top_k", "-3", "an integer >= -1 (-1 = all)"),
    ("early_stopping.patience", "-1", "an integer >= 0"),
    ("seed_everything", "-1", "an integer >= 0 and < 4294967296"),
    ("model.predict_budget", "-1", "a fraction in (0, 1] (0.3 = 30% of the pairs) for model.predict_policy="),
    ("model.predict_policy", "best", "must be one of threshold, topk_percent, topk_per_image, mst_budget"),
]


def _setting_case(key: str, value: str):
    def case(ctx):
        cfg = mini_config(ctx.root, ctx.tmp)
        if not value.startswith("yaml:"):
            return fit_error(ctx.capsys, cfg, f"--{key}={value}")
        *sections, leaf = key.split(".")
        text = "".join(f"{'  ' * k}{section}:\n" for k, section in enumerate(sections))
        (ctx.tmp / "setting.yaml").write_text(text + f"{'  ' * len(sections)}{leaf}: {value[5:]}\n")
        return fit_error(ctx.capsys, cfg, "-c", str(ctx.tmp / "setting.yaml"))

    return case


for _key, _value, _words in MEANINGLESS_SETTINGS:
    CASES[f"{_key} {_value.removeprefix('yaml:')}"] = (_setting_case(_key, _value), [_key.split(".")[-1], _words])


class _Ctx:
    def __init__(self, root, tmp, capsys, trained, caplog, monkeypatch):
        self.root, self.tmp, self.capsys, self.trained, self.caplog = root, tmp, capsys, trained, caplog
        self.monkeypatch = monkeypatch


@pytest.mark.parametrize("case_id", list(CASES))
def test_bad_input_gives_one_clear_message(
    case_id, synthetic_root, trained_run, tmp_path, capsys, caplog, monkeypatch, work
):
    case, words = CASES[case_id]
    message = case(_Ctx(synthetic_root, tmp_path, capsys, trained_run, caplog, monkeypatch))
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
    split = write_split(tmp_path / "split.json", train=[("Synth003-2", "0")], val=[("Synth004-2", "0")])
    dm = CoVisionDataModule(
        train_roots=[str(root)], split_file=str(split), image_size=28, cache_dir=str(tmp_path / "c")
    )
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 6  # 4 views -> 6 pairs, duplicates merged


# --------------------------------------------------------------------------- inputs that must simply work
def test_safetensors_named_bin_loads_by_content(tmp_path):
    from safetensors.torch import save_file

    source = build_aggregator("tiny")
    path = tmp_path / "pytorch_model.bin"
    save_file(source.state_dict(), str(path))
    target = build_aggregator("tiny")
    load_aggregator_weights(target, path)
    assert all(torch.equal(a, b) for a, b in zip(source.state_dict().values(), target.state_dict().values()))


def test_weights_saved_from_ddp_module_prefix_is_stripped(tmp_path):
    source = build_aggregator("tiny")
    path = tmp_path / "ddp.pt"
    torch.save({f"module.{k}": v for k, v in source.state_dict().items()}, path)
    target = build_aggregator("tiny")
    load_aggregator_weights(target, path)
    assert all(torch.equal(a, b) for a, b in zip(source.state_dict().values(), target.state_dict().values()))


def test_ground_truth_csv_with_byte_order_mark_is_read(synthetic_root, tmp_path):
    root = mini_root(synthetic_root, tmp_path)
    csv = obs(root) / "GroundTruth.csv"
    csv.write_bytes(b"\xef\xbb\xbf" + csv.read_bytes())
    split = write_split(tmp_path / "split.json", train=[("Synth003-2", "0")], val=[("Synth004-2", "0")])
    dm = CoVisionDataModule(
        train_roots=[str(root)], split_file=str(split), image_size=28, cache_dir=str(tmp_path / "c")
    )
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 6


def test_head_checkpoint_saved_from_ddp_module_loads(trained_run, tmp_path, work):
    """Every state-dict key prefixed "module.": stripped (logged), the validation runs."""
    ckpt = torch.load(trained_run.ckpt, weights_only=True)
    ckpt["state_dict"] = {f"module.{k}": v for k, v in ckpt["state_dict"].items()}
    path = tmp_path / "ddp.ckpt"
    torch.save(ckpt, path)
    cli = main(["validate", "-c", str(trained_run.cfg), "--ckpt_path", str(path)])
    assert "val/auc_per_graph" in cli.trainer.callback_metrics


def test_allow_backbone_mismatch_evaluates_with_a_warning(trained_run, tmp_path, work, caplog):
    with caplog.at_level("WARNING"):
        cli = main(
            ["validate", "-c", str(trained_run.cfg), "--ckpt_path", str(trained_run.ckpt), "--data.image_size=42"]
            + ["--model.allow_backbone_mismatch=true"]
        )
    assert "val/auc_per_graph" in cli.trainer.callback_metrics
    assert any("image_size 28 (trained) vs 42" in r.getMessage() for r in caplog.records)
