"""What `sfm reconstruct` says: large photos in one line of ours, SIFT progress per image, a
photo without keypoints named, a model below min_model_size not reported as the model, and a
resumed run saying what it reused and which files changed.

One folder (the 8 photos of photo_helpers plus a blank one) is reconstructed three times in a module
fixture (fresh; resumed with min_model_size 9; resumed again), with PIL's decompression-bomb
limit lowered so that the 256x192 photos are "large"; each test reads what those runs said."""

from __future__ import annotations

import contextlib
import io
import logging
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

sys.path.insert(0, str(Path(__file__).parent))
from photo_helpers import LISTED, make_photo_folder  # noqa: E402

import covis_lightning.sfm.colmap as colmap  # noqa: E402
from covis_lightning.pairs.pairs_file import write_pairs  # noqa: E402
from covis_lightning.sfm.__main__ import main  # noqa: E402
from covis_lightning.sfm.stages import describe_change, reusable, save_record  # noqa: E402

LIMIT = 40_000  # pixels: 256x192 (49,152) is over it, 224x168 (37,632) is not, nothing is over 2 x


class _Lines(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(f"{record.levelname} {record.getMessage()}")


def _cli(*args: str) -> tuple[int, str]:
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["reconstruct", *args, "--num-threads", "2"])
    return code, printed.getvalue()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    photos = make_photo_folder(base / "photos")
    Image.fromarray(np.full((168, 224, 3), 128, np.uint8)).save(photos / "blank.png")  # no corner anywhere
    write_pairs(base / "pairs.txt", [(LISTED[k], LISTED[k + 1]) for k in range(7)])
    common = ("--images", str(photos), "--pairs", str(base / "pairs.txt"), "--out", str(base / "out"))
    handler = _Lines()
    logger = logging.getLogger("covis_lightning.sfm")
    logger.addHandler(handler)
    level = logger.level
    logger.setLevel(logging.INFO)
    try:
        with pytest.MonkeyPatch.context() as patch, warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            patch.setattr(Image, "MAX_IMAGE_PIXELS", LIMIT)
            patch.setattr(colmap, "PROGRESS_POLL_S", 0.01)
            first = _cli(*common)
            first_lines = list(handler.lines)
            small = _cli(*common, "--resume", "--min-model-size", "9")
            again = _cli(*common, "--resume", "--min-model-size", "9")
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    return {
        "base": base,
        "first": first,
        "small": small,
        "again": again,
        "lines": first_lines,
        "pil_warnings": [w for w in caught if issubclass(w.category, Image.DecompressionBombWarning)],
    }


def test_photos_over_pils_warning_limit_are_one_line_of_ours_naming_them(runs):
    said = [line for line in runs["lines"] if "decompression-bomb" in line]
    assert len(said) == 1 and said[0].startswith("WARNING 2 photo(s) of ")
    assert "limit (0.04 MP, PIL.Image.MAX_IMAGE_PIXELS) and are read anyway: " in said[0]
    assert "d.JPG (192x256, 0.0492 MP), IMG_10.JPG (256x192, 0.0492 MP); a photo over 0.08 MP is refused" in said[0]
    assert runs["pil_warnings"] == []  # PIL's own two-line warning never reaches the user
    assert runs["first"][0] == 0  # and they were read: the model is built


def test_a_photo_over_twice_the_limit_is_refused_in_one_line(runs, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 20_000)  # 49,152 > 2 x 20,000
    base = runs["base"]
    code = main(["reconstruct", "--images", str(base / "photos"), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    refused = f"covis_lightning.sfm: error: cannot read image {base / 'photos' / 'd.JPG'}: Image size (49152 pixels)"
    assert err[0].startswith(f"{refused} exceeds")


def test_sift_extraction_says_its_progress_per_image(runs):
    progress = [line for line in runs["lines"] if line.startswith("INFO SIFT features: ")]
    partial = [
        line
        for line in progress
        if re.fullmatch(r"INFO SIFT features: [1-8]/9 images in .+ \(.+ s/image\), ETA .+", line)
    ]
    assert partial, progress  # at least one line while extracting
    assert re.fullmatch(r"INFO SIFT features: 9/9 images in .+", progress[-1])
    counts = [int(line.split(": ")[1].split("/")[0]) for line in progress]
    assert counts == sorted(set(counts))  # each line says more images than the one before


def test_a_photo_without_keypoints_is_named(runs):
    said = [line for line in runs["lines"] if "no SIFT keypoints" in line]
    assert len(said) == 1 and said[0].startswith("WARNING 1 photo(s) of ")
    assert said[0].endswith("have no SIFT keypoints (blank, blurred or too small?) and cannot be registered: blank.png")


def test_a_model_below_min_model_size_is_not_reported_as_the_model(runs):
    code, printed = runs["small"]
    out = runs["base"] / "out"
    line = next(line for line in printed.splitlines() if line.startswith("  model "))
    match = re.fullmatch(
        r"  model +none \(the largest model registers (\d) images, fewer than min_model_size 9; "
        r"not exported \(COLMAP's model is in (.+)\)\)",
        line,
    )
    assert code == 1 and match, line  # exit status 1: no model
    assert 3 <= int(match.group(1)) <= 8 and Path(match.group(2)).parent == out / "work" / "sparse"
    assert f"registered images  {match.group(1)} of 9" in printed  # the figures say what COLMAP built
    assert not (out / "model").exists()


def test_a_resumed_run_says_what_it_reused_and_how_long_that_saved(runs):
    first = next(line for line in runs["first"][1].splitlines() if line.startswith("  time "))
    features_s = re.search(r"features (\d+\.\d) s,", first).group(1)
    small = next(line for line in runs["small"][1].splitlines() if line.startswith("  time "))
    assert re.fullmatch(
        rf"  time +\d+\.\d s \(features reused \({features_s} s saved\), matching \d+\.\d s, mapping \d+\.\d s\)", small
    )
    again = next(line for line in runs["again"][1].splitlines() if line.startswith("  time "))
    assert re.fullmatch(
        rf"  time +\d+\.\d s \(features reused \({features_s} s saved\), "
        r"matching \+ mapping reused \(\d+\.\d s saved\)\)",
        again,
    )


def test_a_recomputed_stage_names_the_files_that_changed(tmp_path, caplog):
    images = [{"name": "a.jpg", "sha256": "1"}, {"name": "b.jpg", "sha256": "2"}, {"name": "c.jpg", "sha256": "3"}]
    record = tmp_path / "features.json"
    save_record(record, {"images": images, "max_num_features": 8192}, {})
    now = [{"name": "a.jpg", "sha256": "1"}, {"name": "b.jpg", "sha256": "9"}, {"name": "d.jpg", "sha256": "4"}]
    with caplog.at_level(logging.INFO, logger="covis_lightning.sfm.stages"):
        assert reusable(record, {"images": now, "max_num_features": 4096}, "features") is None
    assert f"features: recomputing, changed since {record}: images (changed b.jpg; added d.jpg; removed c.jpg), " in (
        caplog.text
    )
    assert caplog.text.rstrip().endswith("max_num_features")
    assert describe_change("images", images, images[::-1]) == "images (same files, another order)"
    many = [{"name": f"{k}.jpg", "sha256": "x"} for k in range(12)]
    assert (
        describe_change("images", [], many)
        == "images (added 0.jpg, 1.jpg, 2.jpg, 3.jpg, 4.jpg, 5.jpg, 6.jpg, 7.jpg, 8.jpg, 9.jpg and 2 more)"
    )
