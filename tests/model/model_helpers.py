"""Helpers of the model tests: a folder of random-noise photos, and a predict run that counts what it scored."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import lightning as L
import numpy as np
from PIL import Image

from covis_lightning.data.datamodule import CoVisionDataModule
from covis_lightning.model.module import CoVisModel


def random_photos(folder: Path, n: int = 9, seed: int = 1) -> Path:
    """``n`` 32x32 random-noise PNGs ``img0.png`` ... in a new ``folder`` (the same pixels for a seed)."""
    folder.mkdir()
    rng = np.random.default_rng(seed)
    for k in range(n):
        Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(folder / f"img{k}.png")
    return folder


def counted_predict(
    tmp_path: Path, photos: Path, candidates: str, out: str, expand: int = 0, num_workers: int = 0, callbacks=()
):
    """A tiny zero-shot predict of ``photos`` into ``tmp_path / out`` with ``model.predict_candidates``
    ``candidates`` (2 nearest per photo, ``expand`` more by score): (the model, the (i, j) pairs its
    head scored, the views whose patches it embedded)."""
    model = CoVisModel(
        backbone="tiny",
        head="zero_shot",
        layers="all",
        image_size=28,
        predict_dir=str(tmp_path / out),
        predict_candidates=candidates,
        predict_candidates_per_photo=2,
        predict_candidates_expand=expand,
    )
    scored: list[tuple[int, int]] = []
    forward_batch = model.forward_batch

    def counting(batch, patch_tokens=None):
        pairs, views = batch.pairs, batch.view_index
        scored.extend((int(views[b, i]), int(views[b, j])) for b, i, j in pairs.tolist())
        return forward_batch(batch, patch_tokens=patch_tokens)

    model.forward_batch = counting  # type: ignore[method-assign]
    patch_calls = []
    embed = model.backbone.embed_patches

    def counting_embed(images):
        patch_calls.append(images.shape[0] * images.shape[1])
        return embed(images)

    model.backbone.embed_patches = counting_embed  # type: ignore[method-assign]
    data = CoVisionDataModule(predict_folder=str(photos), image_size=28, eval_batch_size=4, num_workers=num_workers)
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_progress_bar=False,
        enable_checkpointing=False,
        callbacks=list(callbacks),
    )
    trainer.predict(model, datamodule=data, return_predictions=False)
    return model, scored, sum(patch_calls)


class Interrupted(Exception):
    pass


def resumable_predict(
    photos: str, out: str, stop_after: int = -1, kill: bool = False, log_file: str | None = None, expand: int = 0
):
    """Retrieval-candidate predict of ``photos`` into ``out`` (tiny zero-shot, 2 pairs a batch, 2
    nearest per photo and ``expand`` more per photo by score: model/predict_expansion.py);
    returns the pairs the head scored. The head's ``stop_after``-th call, before it runs, ends
    the process (SIGKILL, ``kill``) or raises ``Interrupted``. ``log_file`` gets one line per scored pair."""
    model = CoVisModel(
        backbone="tiny",
        head="zero_shot",
        layers="all",
        image_size=28,
        predict_dir=out,
        predict_candidates="retrieval",
        predict_candidates_per_photo=2,
        predict_candidates_expand=expand,
    )
    scored: list[tuple[int, int]] = []
    forward_batch = model.forward_batch

    def counting(batch, patch_tokens=None):
        if len(scored) // 2 == stop_after:
            if kill:
                os.kill(os.getpid(), signal.SIGKILL)
            raise Interrupted
        out_ = forward_batch(batch, patch_tokens=patch_tokens)
        pairs = [(int(batch.view_index[b, i]), int(batch.view_index[b, j])) for b, i, j in batch.pairs.tolist()]
        scored.extend(pairs)
        if log_file:
            with open(log_file, "a") as handle:
                handle.writelines(f"{i} {j}\n" for i, j in pairs)
        return out_

    model.forward_batch = counting  # type: ignore[method-assign]
    data = CoVisionDataModule(predict_folder=photos, image_size=28, eval_batch_size=2)
    trainer = L.Trainer(
        accelerator="cpu", devices=1, logger=False, enable_progress_bar=False, enable_checkpointing=False
    )
    trainer.predict(model, datamodule=data, return_predictions=False)
    return scored, model


def sigkilled_predict(photos: Path, out: Path, stop_after: int, expand: int = 0) -> list[tuple[int, int]]:
    """``resumable_predict`` in a new process, SIGKILLed at the head's ``stop_after``-th call: the pairs
    its head scored before (one line each in a log beside ``out``)."""
    heads = out.with_name(out.name + "_head_calls.txt")
    script = (
        "import sys; sys.path.insert(0, sys.argv[1]); from model_helpers import resumable_predict; "
        "resumable_predict(sys.argv[2], sys.argv[3], stop_after=int(sys.argv[5]), kill=True, log_file=sys.argv[4], "
        "expand=int(sys.argv[6]))"
    )
    here = str(Path(__file__).parent)
    args = [str(photos), str(out), str(heads), str(stop_after), str(expand)]
    done = subprocess.run([sys.executable, "-c", script, here, *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == -signal.SIGKILL, done.stderr[-2000:]
    return [tuple(map(int, line.split())) for line in heads.read_text().splitlines()]  # type: ignore[misc]
