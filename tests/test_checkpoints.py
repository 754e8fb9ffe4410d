"""Safe loading: a checkpoint or weights file that would run code when unpickled is refused with one
clear message (and the code never runs); a head checkpoint whose architecture disagrees with the
config fails naming the field."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from covis_lightning.backbone import build_aggregator, load_aggregator_weights
from covis_lightning.checkpoints import safe_torch_load
from covis_lightning.cli import main
from covis_lightning.errors import UnreadableCheckpointError, UnsafeCheckpointError
from covis_lightning.model import CoVisModel


class _WritesMarker:
    """Unpickling this object calls ``open(marker, "w")``: a stand-in for arbitrary code."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _malicious_checkpoint(path: Path, marker: Path, base: dict | None = None) -> Path:
    payload = dict(base or {"state_dict": {}, "hyper_parameters": {}})
    payload["payload"] = _WritesMarker(marker)
    torch.save(payload, path)
    return path


def _cli_error(capsys, args: list[str]) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err  # ONE line, no traceback
    return err[0]


def test_the_marker_payload_really_runs_code_when_unpickled_unsafely(tmp_path):
    """Guards the test itself: the payload is live (weights_only=False would create the marker)."""
    marker = tmp_path / "pwned"
    path = _malicious_checkpoint(tmp_path / "evil.ckpt", marker)
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_safe_torch_load_refuses_code_in_one_message_even_when_the_environment_forces_unsafe_loads(
    tmp_path, monkeypatch
):
    """torch.load's own default turns unsafe under TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1 (a setting some
    old tutorials give): the loader says weights_only=True itself, so the pickle is still refused."""
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    marker = tmp_path / "pwned"
    evil = _malicious_checkpoint(tmp_path / "evil.ckpt", marker)
    with pytest.raises(UnsafeCheckpointError) as err:
        safe_torch_load(evil, what="head checkpoint")
    message = str(err.value)
    assert message.startswith(f"head checkpoint {evil}: refused to load: ") and "\n" not in message
    assert "(unsupported global io.open)" in message
    assert not marker.exists()


def _legacy_pickle(path: Path) -> Path:
    import pickle

    with open(path, "wb") as handle:
        pickle.dump({"epoch": 3, "weights": [1.0, 2.0]}, handle, protocol=4)
    return path


def _truncated_zip(path: Path) -> Path:
    torch.save({"state_dict": {"w": torch.ones(64)}}, path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda p: p.write_bytes(b"xyz: not a checkpoint") and p, "not a torch file"),
        (lambda p: p.write_bytes(bytes(range(7, 250))) and p, "not a torch file"),
        (lambda p: p.write_text("epoch: 3\nlr: 0.001\n") and p, "not a torch file"),
        (lambda p: p.write_bytes(b"") or p, "empty file"),
        (_truncated_zip, "damaged or truncated zip archive"),
        (_legacy_pickle, "a pickle, not a zip-format torch.save file"),
    ],
    ids=["pickle-like bytes", "random bytes", "a YAML file", "empty", "truncated zip", "plain pickle"],
)
def test_a_file_torch_cannot_read_is_unreadable_never_called_unsafe(tmp_path, make, reason):
    """Damage is not danger: bytes torch cannot parse get one short reason, and never the 'could
    run code' refusal that belongs to a pickle naming a global (which once misled users about a
    truncated download)."""
    path = make(tmp_path / "file.ckpt")
    for mmap in (False, True):
        with pytest.raises(UnreadableCheckpointError) as err:
            safe_torch_load(path, mmap=mmap)
        assert str(err.value) == f"{path}: not a readable torch file ({reason})"
        assert err.value.reason == reason and "run code" not in str(err.value)


def test_cli_names_an_unreadable_ckpt_path_and_its_reason(tmp_path, capsys):
    path = tmp_path / "download.ckpt"
    path.write_bytes(bytes(range(7, 250)))
    line = _cli_error(capsys, ["validate", "-c", "experiments/demo.yaml", "--ckpt_path", str(path)])
    assert line.endswith(f"--ckpt_path {path}: not a readable checkpoint (not a torch file)"), line


def test_legacy_non_zip_weights_load_without_mmap(tmp_path):
    """torch.save(..., _use_new_zipfile_serialization=False) files cannot be memory-mapped: the
    weights loader retries them without mmap instead of calling them unreadable."""
    src, dst = build_aggregator("tiny"), build_aggregator("tiny")
    torch.save(src.state_dict(), tmp_path / "legacy.pt", _use_new_zipfile_serialization=False)
    load_aggregator_weights(dst, tmp_path / "legacy.pt")
    for key, value in src.state_dict().items():
        torch.testing.assert_close(dst.state_dict()[key], value, rtol=0, atol=0)


def test_a_checkpoint_saved_on_a_gpu_loads_onto_the_cpu(tmp_path, monkeypatch):
    """A .ckpt written by a GPU run names its tensors' device "cuda:0"; it loads on a CPU-only host
    (and onto the CPU on a GPU host)."""
    import torch.serialization

    with monkeypatch.context() as patch:  # what torch.save records for a tensor on the first GPU
        patch.setattr(torch.serialization, "location_tag", lambda storage: "cuda:0")
        torch.save({"state_dict": {"w": torch.arange(3.0)}}, tmp_path / "gpu.ckpt")
    loaded = safe_torch_load(tmp_path / "gpu.ckpt")
    assert loaded["state_dict"]["w"].device == torch.device("cpu")
    assert torch.equal(loaded["state_dict"]["w"], torch.arange(3.0))


def test_cli_refuses_a_code_running_checkpoint(trained_run, tmp_path, capsys):
    marker = tmp_path / "pwned"
    base = torch.load(trained_run.ckpt, weights_only=True)
    evil = _malicious_checkpoint(tmp_path / "evil.ckpt", marker, base)
    message = _cli_error(capsys, ["validate", "-c", str(trained_run.cfg), "--ckpt_path", str(evil)])
    assert str(evil) in message and "refused" in message and "io.open" in message
    assert not marker.exists()


def test_module_load_from_checkpoint_refuses_a_code_running_checkpoint(trained_run, tmp_path):
    marker = tmp_path / "pwned"
    base = torch.load(trained_run.ckpt, weights_only=True)
    evil = _malicious_checkpoint(tmp_path / "evil.ckpt", marker, base)
    with pytest.raises(Exception) as err:
        CoVisModel.load_from_checkpoint(evil, weights_only=True)
    assert "weights_only" in str(err.value) or "refused" in str(err.value)
    assert not marker.exists()


def test_backbone_weights_refuse_a_code_running_file(tmp_path):
    marker = tmp_path / "pwned"
    module = build_aggregator("tiny")
    evil = _malicious_checkpoint(tmp_path / "evil.pt", marker, {"model": dict(module.state_dict())})
    with pytest.raises(ValueError) as err:
        load_aggregator_weights(module, evil)
    assert str(evil) in str(err.value) and "refused" in str(err.value)
    assert not marker.exists()


def test_safetensors_weights_load(tmp_path):
    from safetensors.torch import save_file

    source = build_aggregator("tiny")
    path = tmp_path / "w.safetensors"
    save_file({f"aggregator.{k}": v.contiguous() for k, v in source.state_dict().items()}, str(path))
    target = build_aggregator("tiny")
    report = load_aggregator_weights(target, path)
    assert report["loaded"] > 0
    for key, value in source.state_dict().items():
        assert torch.equal(target.state_dict()[key], value), key


@pytest.mark.parametrize("field,value", [("layers", "2-4"), ("pair_features", "simple"), ("head", "standard")])
def test_head_checkpoint_with_other_architecture_names_the_field(trained_run, capsys, field, value):
    message = _cli_error(
        capsys,
        ["validate", "-c", str(trained_run.cfg), "--ckpt_path", str(trained_run.ckpt), f"--model.{field}={value}"],
    )
    assert f"model.{field}" in message and str(trained_run.ckpt) in message


def test_trainer_checkpoints_load_with_weights_only(trained_run):
    """Everything a fit writes into a .ckpt is loadable by the restricted unpickler."""
    state = torch.load(trained_run.ckpt, weights_only=True)
    assert {"state_dict", "hyper_parameters", "optimizer_states", "loops", "callbacks"} <= set(state)
