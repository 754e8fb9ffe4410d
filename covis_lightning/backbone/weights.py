"""Loading VGGT aggregator weights from .safetensors, .pt or a Hugging Face hub id."""

from __future__ import annotations

import hashlib
import logging
import os
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from covis_lightning.checkpoints import safe_torch_load
from covis_lightning.errors import UnreadableCheckpointError, UnsafeCheckpointError, WeightLoadError
from covis_lightning.io import file_sha256

logger = logging.getLogger(__name__)

PREFIX = "aggregator."
HUB_FILES = ("model.safetensors", "model.pt")
_MAX_LISTED = 20


def _listing(title: str, names: list[str]) -> str:
    shown = ", ".join(names[:_MAX_LISTED])
    more = f" ... and {len(names) - _MAX_LISTED} more" if len(names) > _MAX_LISTED else ""
    return f"  {title} ({len(names)}): {shown}{more}"


def state_dict_mismatches(
    target: Mapping[str, torch.Tensor],
    source: Mapping[str, torch.Tensor],
    *,
    source_name: str = "checkpoint",
    target_name: str = "module",
    missing: str = "missing keys",
    unexpected: str = "unexpected keys",
) -> list[str]:
    """Why ``source`` does not load strictly into a module whose state dict is ``target``:
    one listing line each for missing keys, unexpected keys and shape mismatches (all of
    them, where torch would stop at the first). Empty when it fits."""
    lines = []
    absent = sorted(set(target) - set(source))
    extra = sorted(set(source) - set(target))
    mis_shaped = sorted(
        f"{key} ({source_name} {tuple(source[key].shape)}, {target_name} {tuple(target[key].shape)})"
        for key in set(target) & set(source)
        if tuple(source[key].shape) != tuple(target[key].shape)
    )
    if absent:
        lines.append(_listing(missing, absent))
    if extra:
        lines.append(_listing(unexpected, extra))
    if mis_shaped:
        lines.append(_listing("shape mismatches", mis_shaped))
    return lines


def _resolve(source: str | os.PathLike) -> Path:
    path = Path(source).expanduser()
    if path.exists():
        return path
    text = os.fspath(source)
    looks_like_hub_id = text.count("/") == 1 and not text.startswith((".", "/", "~")) and not path.suffix
    if not looks_like_hub_id:
        raise WeightLoadError(f"weights file not found: {text}")
    return _fetch_from_hub(text)


# How to do without the hub; every "cannot reach the hub" message ends with it.
_LOCAL_HINT = (
    "download the weights once where there is network, or point model.weights "
    "(or the COVIS_VGGT_WEIGHTS environment variable) at a local .safetensors / .pt file"
)


def _fetch_from_hub(repo: str) -> Path:
    """The first of ``HUB_FILES`` that hub repo ``repo`` has, downloaded into (or found in) the hub cache.

    One HEAD request per file decides whether the hub can be reached, without the client's
    retries (huggingface_hub retries a failed HEAD five times with backoff, ~25 s a file, and then
    reports it as ``LocalEntryNotFoundError``, which since 2.x subclasses ``EntryNotFoundError``:
    "no network" then read as "the repo has none of the files"). Offline (``HF_HUB_OFFLINE``, or
    the HEAD fails without an HTTP answer) only the local cache is used, and its miss is said as
    "no network", in one line.
    """
    try:
        import huggingface_hub
        from huggingface_hub import get_hf_file_metadata, hf_hub_download, hf_hub_url
    except ImportError:  # a default dependency: only a broken or partial install lacks it
        raise WeightLoadError(
            f"loading {repo!r} from the Hugging Face hub needs huggingface_hub: "
            "pip install huggingface_hub, "
            "or pass a local .safetensors / .pt path"
        ) from None
    try:  # its home moved between huggingface_hub releases
        from huggingface_hub.errors import EntryNotFoundError, HfHubHTTPError
    except ImportError:
        from huggingface_hub.utils import EntryNotFoundError, HfHubHTTPError

    def cached() -> Path | None:
        for filename in HUB_FILES:
            try:
                return Path(hf_hub_download(repo_id=repo, filename=filename, local_files_only=True))
            except (EntryNotFoundError, FileNotFoundError):  # not in the cache
                continue
        return None

    if _hub_offline(huggingface_hub):
        found = cached()
        if found is None:
            raise WeightLoadError(
                f"hub repo {repo!r} is not in the local Hugging Face cache and HF_HUB_OFFLINE is set (no network): "
                + _LOCAL_HINT
            )
        return found
    for filename in HUB_FILES:
        try:
            get_hf_file_metadata(hf_hub_url(repo_id=repo, filename=filename))  # one request, no retries
        except EntryNotFoundError:  # an HTTP 404 for this file: the repo has not got it
            continue
        except HfHubHTTPError as err:  # an HTTP answer: no such repo, gated, server error, ...
            raise WeightLoadError(f"cannot fetch {filename} of hub repo {repo!r}: {_first_line(err)}") from None
        except Exception as err:  # no HTTP answer at all: no network, DNS, proxy, refused, timed out
            found = cached()
            if found is not None:
                logger.warning("cannot reach the Hugging Face hub (%s); using the cached %s", _first_line(err), found)
                return found
            raise WeightLoadError(
                f"cannot reach the Hugging Face hub to fetch {repo!r} (no network? {_first_line(err)}), "
                "and it is not in the local cache: " + _LOCAL_HINT
            ) from None
        try:
            return Path(hf_hub_download(repo_id=repo, filename=filename))
        except Exception as err:  # the connection dropped during the download, disk full, ...
            raise WeightLoadError(f"cannot fetch {filename} of hub repo {repo!r}: {_first_line(err)}") from None
    raise WeightLoadError(f"hub repo {repo!r} has none of {HUB_FILES}")


def _hub_offline(huggingface_hub) -> bool:
    """HF_HUB_OFFLINE as the hub client reads it (at its import, so read from the client)."""
    is_offline_mode = getattr(huggingface_hub, "is_offline_mode", None)
    if callable(is_offline_mode):
        return bool(is_offline_mode())
    return bool(getattr(huggingface_hub.constants, "HF_HUB_OFFLINE", False))


def _first_line(err: BaseException) -> str:
    return (str(err).strip().splitlines() or [type(err).__name__])[0]


DDP_PREFIX = "module."  # torch DistributedDataParallel / DataParallel wrap every key in it


def _strip_ddp(keys: list[str]) -> int:
    """Length of the prefix to drop from every key: a state dict saved from a DDP-wrapped model
    has "module." on ALL keys; stripping it is the only reading that can fit the aggregator."""
    return len(DDP_PREFIX) if keys and all(k.startswith(DDP_PREFIX) for k in keys) else 0


def is_safetensors_file(path: Path) -> bool:
    """By content, not by name: 8 bytes of header length (little endian), then a JSON header."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(9)
    except OSError:
        return False
    return len(head) == 9 and head[8:9] == b"{" and int.from_bytes(head[:8], "little") < os.path.getsize(path)


def _read_safetensors(path: Path, wanted) -> tuple[dict[str, torch.Tensor], Counter]:
    """Read only the tensors ``wanted(key)`` accepts (the heads are never materialised)."""
    from safetensors import SafetensorError, safe_open

    tensors: dict[str, torch.Tensor] = {}
    skipped: Counter[str] = Counter()
    try:
        with safe_open(os.fspath(path), framework="pt", device="cpu") as handle:
            keys = list(handle.keys())
            cut = _strip_ddp(keys)
            use_prefix = any(key[cut:].startswith(PREFIX) for key in keys)
            for key in keys:
                name = wanted(key[cut:], use_prefix)
                if name is None:
                    skipped[key[cut:].split(".", 1)[0]] += 1
                else:
                    tensors[name] = handle.get_tensor(key)
    except SafetensorError as err:  # truncated / damaged header or data
        raise WeightLoadError(f"weights file {path}: not a readable .safetensors file ({err})") from None
    return tensors, skipped


def _read_torch(path: Path, wanted) -> tuple[dict[str, torch.Tensor], Counter]:
    if os.path.getsize(path) == 0:
        raise WeightLoadError(f"weights file {path} is empty (0 bytes): an interrupted download or copy?")
    try:
        try:
            obj = safe_torch_load(path, what="weights file", mmap=True)
        except UnreadableCheckpointError:  # legacy (non-zip) files cannot be memory-mapped
            obj = safe_torch_load(path, what="weights file")
    except UnsafeCheckpointError as err:  # a pickle that would run code: one clear error
        raise WeightLoadError(str(err)) from None
    except UnreadableCheckpointError as err:
        raise WeightLoadError(
            f"weights file {path}: not a readable torch file ({err.reason}); truncated, or not .pt/.safetensors?"
        ) from None
    for wrapper in ("model", "state_dict"):
        if isinstance(obj, dict) and isinstance(obj.get(wrapper), dict):
            obj = obj[wrapper]
            break
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise WeightLoadError(f"{path}: expected a state dict of tensors (flat or under 'model'/'state_dict')")
    cut = _strip_ddp(list(obj))
    if cut:
        logger.info("%s: every key starts with %r (saved from a DDP-wrapped model); stripped it", path, DDP_PREFIX)
    obj = {key[cut:]: value for key, value in obj.items()}
    use_prefix = any(key.startswith(PREFIX) for key in obj)
    tensors: dict[str, torch.Tensor] = {}
    skipped: Counter[str] = Counter()
    for key, value in obj.items():
        name = wanted(key, use_prefix)
        if name is None:
            skipped[key.split(".", 1)[0]] += 1
        else:
            tensors[name] = value
    return tensors, skipped


def _wanted(key: str, use_prefix: bool):
    """Module key for a checkpoint key, or None to skip it.

    A full VGGT checkpoint has ``aggregator.*`` plus head keys; a bare aggregator state
    dict (as saved from this module) has no prefix and is used whole.
    """
    if not use_prefix:
        return key
    return key[len(PREFIX) :] if key.startswith(PREFIX) else None


_FINGERPRINT_WHOLE = 64 << 20  # files up to 64 MiB are hashed whole
_FINGERPRINT_SAMPLE = 1 << 20


def weights_fingerprint(path: str | os.PathLike) -> str:
    """Identity of a weights file, for checking that a head is used with the backbone it was trained on.

    ``sha256:<hex>`` of the whole file up to 64 MiB; for larger files (VGGT-1B is 5 GB, hashing it
    on every run would cost seconds) ``sha256s:<hex>`` of its size and five 1 MiB samples (start,
    quarters, end): two different trainings or presets differ there, and a copy or a new mtime
    does not change it.
    """
    path = Path(path)
    size = path.stat().st_size
    if size <= _FINGERPRINT_WHOLE:
        return f"sha256:{file_sha256(path)}"
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        digest.update(str(size).encode())
        for offset in (0, size // 4, size // 2, 3 * size // 4, size - _FINGERPRINT_SAMPLE):
            handle.seek(offset)
            digest.update(handle.read(_FINGERPRINT_SAMPLE))
    return f"sha256s:{digest.hexdigest()}"


def load_aggregator_weights(module: nn.Module, source: str | os.PathLike) -> dict:
    """Strictly load aggregator weights into ``module``; returns a small report dict.

    ``source``: a local ``.safetensors``, a local ``.pt``/``.pth`` (flat, or wrapped under
    "model"/"state_dict"; read with ``weights_only=True``), or a hub id such as
    ``"facebook/VGGT-1B"`` (needs huggingface_hub). Only ``aggregator.*`` keys are used;
    the skipped head keys are logged with their count. Missing, unexpected and mis-shaped
    keys raise ONE ``WeightLoadError`` listing all of them. A module built on the meta
    device is materialised by the load (assign=True).
    """
    path = _resolve(source)
    if path.is_dir():
        raise WeightLoadError(f"weights {path} is a folder, not a .safetensors / .pt file")
    if path.suffix == ".safetensors" or is_safetensors_file(path):  # by content too: .bin is often safetensors
        tensors, skipped = _read_safetensors(path, _wanted)
    else:
        tensors, skipped = _read_torch(path, _wanted)
    if skipped:
        detail = ", ".join(f"{prefix}.*: {n}" for prefix, n in sorted(skipped.items()))
        logger.info("%s: skipped %d non-aggregator keys (%s)", path, sum(skipped.values()), detail)

    expected = module.state_dict()
    problems = state_dict_mismatches(expected, tensors)
    if problems:
        lines = [f"weights {path} do not fit the aggregator:", *problems]
        raise WeightLoadError("\n".join(lines))

    on_meta = any(p.is_meta for p in module.parameters())
    if on_meta:
        # Keep each parameter's dtype; assign=True turns the meta tensors into real ones.
        tensors = {k: v.to(expected[k].dtype) for k, v in tensors.items()}
    module.load_state_dict(tensors, strict=True, assign=on_meta)
    reset_buffers = getattr(module, "reset_buffers", None)
    if on_meta and callable(reset_buffers):
        reset_buffers()
    logger.info("%s: loaded %d aggregator tensors", path, len(tensors))
    return {
        "source": os.fspath(path),
        "loaded": len(tensors),
        "skipped": sum(skipped.values()),
        "fingerprint": weights_fingerprint(path),
    }
