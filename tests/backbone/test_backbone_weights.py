"""load_aggregator_weights: round trips, wrappers, head skipping, clear failures."""

from __future__ import annotations

import builtins
import logging

import pytest
import torch
from safetensors.torch import save_file

from covis_lightning.backbone import WeightLoadError, build_aggregator, load_aggregator_weights


def _pair(preset="tiny-dinov2"):
    torch.manual_seed(0)
    src = build_aggregator(preset).eval()
    with torch.no_grad():
        src.camera_token.normal_()
    torch.manual_seed(1)
    dst = build_aggregator(preset).eval()
    return src, dst


def _full_checkpoint(module):
    """A VGGT-style flat state dict: aggregator.* plus head keys."""
    sd = {f"aggregator.{k}": v.clone() for k, v in module.state_dict().items()}
    sd["camera_head.trunk.weight"] = torch.zeros(3, 3)
    sd["depth_head.proj.weight"] = torch.zeros(2)
    sd["depth_head.proj.bias"] = torch.zeros(2)
    return sd


def _same_outputs(a, b):
    """Every layer of ``a`` and ``b`` (all of them, none missing) gives the same tokens."""
    images = torch.rand(1, 2, 3, 28, 42)
    with torch.no_grad():
        out_a, out_b = a(images), b(images)
    assert list(out_a) == list(out_b) == list(range(1, a.depth + 1))
    for layer in out_a:
        torch.testing.assert_close(out_a[layer], out_b[layer], rtol=0, atol=0)


def test_safetensors_round_trip_skips_heads_and_logs_their_count(tmp_path, caplog):
    src, dst = _pair()
    save_file(_full_checkpoint(src), tmp_path / "model.safetensors")
    with caplog.at_level(logging.INFO, logger="covis_lightning.backbone.weights"):
        report = load_aggregator_weights(dst, tmp_path / "model.safetensors")
    assert report["skipped"] == 3 and report["loaded"] == len(src.state_dict())
    assert "skipped 3 non-aggregator keys" in caplog.text and "depth_head.*: 2" in caplog.text
    _same_outputs(src, dst)


@pytest.mark.parametrize("wrapper", [None, "model", "state_dict"])
def test_pt_round_trip_flat_or_wrapped(tmp_path, wrapper):
    src, dst = _pair("tiny")
    sd = _full_checkpoint(src)
    torch.save(sd if wrapper is None else {wrapper: sd, "epoch": 3}, tmp_path / "model.pt")
    load_aggregator_weights(dst, tmp_path / "model.pt")
    _same_outputs(src, dst)


def test_bare_state_dict_of_this_module_loads(tmp_path):
    src, dst = _pair()
    torch.save(src.state_dict(), tmp_path / "agg.pt")
    load_aggregator_weights(dst, str(tmp_path / "agg.pt"))
    _same_outputs(src, dst)


def test_meta_built_module_is_materialised_by_the_load(tmp_path):
    src, _ = _pair()
    save_file(_full_checkpoint(src), tmp_path / "model.safetensors")
    with torch.device("meta"):
        dst = build_aggregator("tiny-dinov2")
    load_aggregator_weights(dst, tmp_path / "model.safetensors")
    assert not any(t.is_meta for t in list(dst.parameters()) + list(dst.buffers()))
    _same_outputs(src, dst.eval())
    built = build_aggregator("tiny-dinov2", weights=tmp_path / "model.safetensors").eval()
    _same_outputs(src, built)


def test_renamed_and_reshaped_keys_fail_with_one_message_naming_them(tmp_path):
    src, dst = _pair()
    sd = _full_checkpoint(src)
    sd["aggregator.frame_blocks.1.attn.qkv.wieght"] = sd.pop("aggregator.frame_blocks.1.attn.qkv.weight")
    sd["aggregator.camera_token"] = torch.zeros(1, 2, 1, 32)
    save_file(sd, tmp_path / "bad.safetensors")
    with pytest.raises(WeightLoadError) as info:
        load_aggregator_weights(dst, tmp_path / "bad.safetensors")
    text = str(info.value)
    assert "missing keys (1): frame_blocks.1.attn.qkv.weight" in text
    assert "unexpected keys (1): frame_blocks.1.attn.qkv.wieght" in text
    assert "camera_token (checkpoint (1, 2, 1, 32), module (1, 2, 1, 64))" in text
    assert "bad.safetensors" in text


def test_missing_file_and_missing_hub_client_get_clear_errors(tmp_path, monkeypatch):
    _, dst = _pair("tiny")
    with pytest.raises(WeightLoadError, match="weights file not found: .*nope.safetensors"):
        load_aggregator_weights(dst, tmp_path / "nope.safetensors")
    real_import = builtins.__import__

    def no_hub(name, *args, **kwargs):
        if name.startswith("huggingface_hub"):
            raise ImportError("no module named huggingface_hub")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_hub)
    with pytest.raises(WeightLoadError, match="pip install huggingface_hub"):
        load_aggregator_weights(dst, "facebook/VGGT-1B")


# --------------------------------------------------------------------------- the hub without network
# The real hub client, in a fresh process (it reads HF_HUB_OFFLINE / HF_ENDPOINT / HF_HOME at import) with
# an empty cache, against an endpoint of this test: no network must be said as such, in one line, after
# at most one request. One process runs the three cases (a torch import costs seconds here).
_HUB_PROBE = """
import json, sys, time
import huggingface_hub.constants
from covis_lightning.backbone import WeightLoadError, build_aggregator, load_aggregator_weights

def attempt():
    start = time.monotonic()
    try:
        load_aggregator_weights(build_aggregator("tiny"), "facebook/VGGT-1B")
    except WeightLoadError as err:
        return [time.monotonic() - start, str(err)]
    return [0.0, "no error"]

results = {}
huggingface_hub.constants.HF_HUB_OFFLINE = True  # what HF_HUB_OFFLINE=1 sets at the client's import
results["offline"] = attempt()
huggingface_hub.constants.HF_HUB_OFFLINE = False
results["hang_up"] = attempt()
print("next", flush=True)
sys.stdin.readline()  # the test closes its endpoint: connections are now refused
results["refused"] = attempt()
# Once cached (the hub cache layout, as a download leaves it), both work without network.
import os, torch
from huggingface_hub.constants import HF_HUB_CACHE
repo = f"{HF_HUB_CACHE}/models--facebook--VGGT-1B"
snapshot = f"{repo}/snapshots/{'0' * 40}"
os.makedirs(snapshot)
os.makedirs(f"{repo}/refs")
with open(f"{repo}/refs/main", "w") as ref:
    ref.write("0" * 40)
torch.save(build_aggregator("tiny").state_dict(), f"{snapshot}/model.pt")
results["cached_refused"] = load_aggregator_weights(build_aggregator("tiny"), "facebook/VGGT-1B")["source"]
huggingface_hub.constants.HF_HUB_OFFLINE = True
results["cached_offline"] = load_aggregator_weights(build_aggregator("tiny"), "facebook/VGGT-1B")["source"]
print(json.dumps(results), flush=True)
"""


class _HangUpEndpoint:
    """A TCP endpoint that accepts each connection and closes it without an HTTP answer; counts them."""

    def __init__(self):
        import socket
        import threading

        self.server = socket.socket()
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(8)
        self.server.settimeout(0.2)
        self.connections = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        self.url = f"http://127.0.0.1:{self.server.getsockname()[1]}"

    def _serve(self):
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            self.connections += 1
            conn.close()

    def close(self):
        self._stop.set()
        self._thread.join()
        self.server.close()


def test_hub_without_network_says_so_in_one_line_after_at_most_one_request(tmp_path):
    import json
    import os
    import subprocess
    import sys

    endpoint = _HangUpEndpoint()
    env = {**os.environ, "HF_HOME": str(tmp_path / "hf"), "HF_ENDPOINT": endpoint.url, "HF_HUB_DISABLE_TELEMETRY": "1"}
    env.pop("HF_HUB_OFFLINE", None)
    probe = subprocess.Popen(
        [sys.executable, "-c", _HUB_PROBE],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert probe.stdout.readline().strip() == "next", probe.communicate(timeout=60)[1]
        offline_requests = endpoint.connections
    finally:
        endpoint.close()
    stdout, stderr = probe.communicate("go\n", timeout=120)
    assert probe.returncode == 0, stderr
    results = json.loads(stdout)
    for case in ("cached_refused", "cached_offline"):
        assert results.pop(case).endswith("model.pt"), case
    assert "using the cached" in stderr, stderr
    for case, (seconds, message) in results.items():
        assert "\n" not in message, (case, message)
        assert "no network" in message and "has none of" not in message, (case, message)
        assert "model.weights" in message and "COVIS_VGGT_WEIGHTS" in message, (case, message)
        assert seconds < 10, (case, f"{seconds:.1f} s to give up (the client's retries take ~25 s a file)")
    assert "Retry" not in stderr, stderr
    assert "HF_HUB_OFFLINE is set" in results["offline"][1], results["offline"][1]
    assert offline_requests == 1, f"{offline_requests} request(s): offline mode must make none, hang-up one"
    assert "Connection refused" in results["refused"][1], results["refused"][1]


def test_small_weights_fingerprint_is_the_sha256_of_the_file(tmp_path):
    """The one file hash (io.file_sha256), with its prefix: the value heads recorded before stays."""
    from covis_lightning.backbone.weights import weights_fingerprint

    path = tmp_path / "w.safetensors"
    path.write_bytes(b"abc")
    assert weights_fingerprint(path) == "sha256:ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
