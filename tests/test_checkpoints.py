"""Safe loading: a checkpoint or weights file that would run code when unpickled is refused with one
clear message (and the code never runs); a head checkpoint whose architecture disagrees with the
config fails naming the field."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from covis_lightning.backbone import build_aggregator, load_aggregator_weights
from covis_lightning.checkpoints import load_lightning_checkpoint, safe_torch_load
from covis_lightning.cli import main
from covis_lightning.errors import CheckpointError, UnreadableCheckpointError, UnsafeCheckpointError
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


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_every_pickle_protocol_is_named_a_pickle(tmp_path, protocol):
    import pickle

    path = tmp_path / "plain.pkl"
    path.write_bytes(pickle.dumps({"epoch": 3}, protocol=protocol))
    with pytest.raises(UnreadableCheckpointError) as err:
        safe_torch_load(path)
    assert err.value.reason == "a pickle, not a zip-format torch.save file"


@pytest.mark.parametrize("head", [b"\x80\x09", b"A\x02", b"Pk"], ids=["0x80 + no protocol", "protocol byte only", "Pk"])
def test_only_a_pickle_marker_and_its_protocol_together_make_a_pickle(tmp_path, head):
    path = tmp_path / "file.bin"
    path.write_bytes(head + b" and more bytes")
    with pytest.raises(UnreadableCheckpointError) as err:
        safe_torch_load(path)
    assert err.value.reason == "not a torch file"


def test_mmap_is_passed_on_to_torch_load(tmp_path, monkeypatch):
    """Weights are memory-mapped (no second copy of a 5 GB file in RAM): the flag must reach torch."""
    path = tmp_path / "w.pt"
    torch.save({"w": torch.ones(2)}, path)
    seen, real_load = [], torch.load
    monkeypatch.setattr(
        torch, "load", lambda *args, **kwargs: seen.append(kwargs.get("mmap")) or real_load(*args, **kwargs)
    )
    safe_torch_load(path, mmap=True)
    safe_torch_load(path)
    assert seen == [True, False]


def test_load_lightning_checkpoint_says_in_one_line_what_is_wrong_with_the_file(tmp_path):
    what = "model.init_head_from"
    missing = tmp_path / "nope.ckpt"
    with pytest.raises(CheckpointError) as err:
        load_lightning_checkpoint(missing, what)
    assert str(err.value) == f"{what} {missing}: no such checkpoint file"
    path = tmp_path / "file.ckpt"
    path.write_bytes(b"\x80\x02 cut short")
    with pytest.raises(CheckpointError) as err:
        load_lightning_checkpoint(path, what)
    assert str(err.value) == f"{what} {path}: not a readable checkpoint (a pickle, not a zip-format torch.save file)"
    both = "'state_dict' / 'pytorch-lightning_version'"
    for saved, absent in [
        ({"state_dict": {}}, "'pytorch-lightning_version'"),
        ({"pytorch-lightning_version": "2.6.6"}, "'state_dict'"),
        ({"epoch": 1}, both),
        ([1, 2], both),
        (3, both),
        (torch.ones(2), both),
    ]:
        torch.save(saved, path)
        with pytest.raises(CheckpointError) as err:
            load_lightning_checkpoint(path, what)
        assert str(err.value) == (
            f"{what} {path}: not a Lightning checkpoint (no {absent}); a backbone weights file belongs in model.weights"
        )
    torch.save({"state_dict": {"w": torch.ones(2)}, "pytorch-lightning_version": "2.6.6"}, path)
    assert torch.equal(load_lightning_checkpoint(path, what)["state_dict"]["w"], torch.ones(2))
    evil = _malicious_checkpoint(tmp_path / "evil.ckpt", tmp_path / "pwned")
    with pytest.raises(UnsafeCheckpointError) as refused:
        load_lightning_checkpoint(evil, what)
    assert str(refused.value).startswith(f"{what} {evil}: refused to load: ")
    with pytest.raises(UnsafeCheckpointError) as refused:
        safe_torch_load(evil)
    assert str(refused.value).startswith(f"checkpoint {evil}: refused to load: ")  # the default ``what``
    assert not (tmp_path / "pwned").exists()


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
