"""``model.init_head_from``: a fit whose heads start from a file's weights (an exported head
checkpoint, or any checkpoint of a run), with a fresh optimizer and epoch count. Bad files are
one line each (the bad-input corpus, test_bad_inputs.py)."""

from __future__ import annotations

import shutil

import torch
import yaml
from run_helpers import run_dirs, tiny_config, trained_tensors, write_yaml

from covis_lightning.cli import main


def test_fit_starts_from_the_files_head_weights_and_a_resume_ignores_the_file(synthetic_root, trained_run, tmp_path):
    init = tmp_path / "init.ckpt"
    shutil.copy(trained_run.ckpt, init)
    want = trained_tensors(init)
    assert torch.load(init, weights_only=True)["optimizer_states"][0][
        "state"
    ]  # a trained run's file, AdamW state and all
    snapshot = tmp_path / "start.pt"
    hook = {"class_path": "run_helpers.HeadSnapshot", "init_args": {"out": str(snapshot)}}
    trainer = {"max_epochs": 1, "limit_train_batches": 1, "callbacks": [hook]}
    cfg = write_yaml(tmp_path / "cfg.yaml", tiny_config(synthetic_root, tmp_path, name="ft", trainer=trainer))
    main(["fit", "-c", str(cfg), "--model.init_head_from", str(init)])

    start = torch.load(snapshot, weights_only=True)
    assert start["heads"].keys() == want.keys()
    for key, tensor in want.items():
        assert torch.equal(start["heads"][key], tensor), f"{key} is not the file's"
    assert (start["epoch"], start["global_step"], start["optimizer_steps"]) == (0, 0, 0)  # a fresh start
    [run] = run_dirs(tmp_path / "runs", "ft")
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["model"]["init_head_from"] == str(init)  # the run's config says where it started

    # A resume with the same config still resumes (the file is no field of the identity rule) and does
    # not read the file, gone by now: the checkpoint's weights, which started from it, win.
    init.unlink()
    main(["fit", "-c", str(cfg), "--model.init_head_from", str(init), "--ckpt_path", "last", "--trainer.max_epochs=2"])
    assert run_dirs(tmp_path / "runs", "ft") == [run]
    assert torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["epoch"] == 1


def test_fit_starts_from_a_bank_heads_exported_checkpoint(synthetic_root, tmp_path):
    """The file fit --ckpt_path refuses (weights only) is the one init_head_from takes."""
    short = {"max_epochs": 1, "limit_train_batches": 1}
    bank = tiny_config(synthetic_root, tmp_path, name="bank", model={"bank": {"a": {"layers": "1-2"}}}, trainer=short)
    main(["fit", "-c", str(write_yaml(tmp_path / "bank.yaml", bank))])
    [bank_run] = run_dirs(tmp_path / "runs", "bank")
    exported = bank_run / "checkpoints" / "heads" / "a" / "best.ckpt"
    assert "optimizer_states" not in torch.load(exported, weights_only=True)

    snapshot = tmp_path / "start.pt"
    hook = {"class_path": "run_helpers.HeadSnapshot", "init_args": {"out": str(snapshot)}}
    single = tiny_config(
        synthetic_root, tmp_path, name="ft", model={"layers": "1-2"}, trainer={**short, "callbacks": [hook]}
    )
    main(["fit", "-c", str(write_yaml(tmp_path / "single.yaml", single)), "--model.init_head_from", str(exported)])
    start, want = torch.load(snapshot, weights_only=True)["heads"], trained_tensors(exported)
    assert start.keys() == want.keys() and all(torch.equal(start[k], want[k]) for k in want)
