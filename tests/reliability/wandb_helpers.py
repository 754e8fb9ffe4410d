"""Read an offline W&B run's ``.wandb`` file with wandb's own protobuf messages.

The file is wandb's transaction log: a 7-byte header (``:W&B``, magic, version), then 32 KiB
blocks of LevelDB-log chunks (crc32, length, type: full / first / middle / last), each record a
serialised ``wandb.proto.wandb_internal_pb2.Record``. wandb 0.31 reads it in its Go core only, so
the framing is read here and every record is parsed by wandb's protobuf class.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path
from typing import Any

from wandb.proto import wandb_internal_pb2

_HEADER = 7
_BLOCK = 32768
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4


def read_records(path: str | Path) -> list[Any]:
    """Every ``Record`` of one ``.wandb`` file, in order."""
    data = Path(path).read_bytes()
    assert data[:4] == b":W&B", f"{path}: not a W&B transaction log"
    records, pos, pending = [], _HEADER, b""
    while pos + _HEADER <= len(data):
        left_in_block = _BLOCK - pos % _BLOCK
        if left_in_block < _HEADER:  # a block's tail too short for a chunk header is zero padding
            pos += left_in_block
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos : pos + _HEADER])
        if kind == 0 and length == 0:
            break  # zeros: the end of what was written
        chunk = data[pos + _HEADER : pos + _HEADER + length]
        pos += _HEADER + length
        if kind in (_FULL, _FIRST):
            pending = chunk
        else:
            pending += chunk
        if kind in (_FULL, _LAST):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            records.append(record)
    return records


def run_records(run_folder: str | Path, timeout: float = 60.0) -> list[Any]:
    """The records of the one ``.wandb`` file of an offline run folder (``wandb/offline-run-*``).

    wandb's core process writes the log on its own schedule: right after ``wandb.finish()`` returns
    the file may still lack the last records, so it is re-read until the exit record is there (or
    ``timeout`` seconds passed: then what is there, for the caller's assertions to judge).
    """
    (log,) = Path(run_folder).glob("*.wandb")
    deadline = time.monotonic() + timeout
    while True:
        records = read_records(log)
        if exit_code(records) is not None or time.monotonic() > deadline:
            return records
        time.sleep(0.5)


def history(records: list[Any]) -> list[dict[str, Any]]:
    """Each history row (one ``wandb.log`` call) as {key: value}."""
    rows = []
    for record in records:
        if record.WhichOneof("record_type") == "history":
            rows.append({_key(item): json.loads(item.value_json) for item in record.history.item})
    return rows


def summary(records: list[Any]) -> dict[str, Any]:
    """The run's final summary (the later summary records update the earlier ones)."""
    out: dict[str, Any] = {}
    for record in records:
        if record.WhichOneof("record_type") == "summary":
            for item in record.summary.update:
                out[_key(item)] = json.loads(item.value_json)
            for item in record.summary.remove:
                out.pop(_key(item), None)
    return out


def metric_definitions(records: list[Any]) -> dict[str, Any]:
    """``define_metric`` calls: name (or glob) -> the MetricRecord."""
    out = {}
    for record in records:
        if record.WhichOneof("record_type") == "metric":
            out[record.metric.name or record.metric.glob_name] = record.metric
    return out


def exit_code(records: list[Any]) -> int | None:
    """The run's exit code (None when the run never recorded an exit: killed, or not finished)."""
    codes = [r.exit.exit_code for r in records if r.WhichOneof("record_type") == "exit"]
    return codes[-1] if codes else None


def _key(item: Any) -> str:
    return item.key or "/".join(item.nested_key)


__all__ = ["read_records", "run_records", "history", "summary", "metric_definitions", "exit_code"]
