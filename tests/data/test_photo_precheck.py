"""Predict's photo-folder pre-check: every listed photo is decoded BEFORE any inference, and
ONE error lists every unreadable file with its problem (data.reader.check_images_decode, the
same check the SfM tool runs before feature extraction). Also: a predict_folder that is a file
is called a file, not "not found"."""

from __future__ import annotations

import io
import logging
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from covis_lightning.backbone.preprocess import image_problem, load_image
from covis_lightning.cli import main
from covis_lightning.data import CoVisionDataModule
from covis_lightning.data.reader import check_images_decode, list_images
from covis_lightning.errors import DataFormatError, ImageLoadError
from covis_lightning.model.module import CoVisModel


def _pixels(width: int, height: int, seed: int = 0) -> np.ndarray:
    # noise: a JPEG of it has a long entropy-coded stream, so a cut lands inside the scan data
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def _jpeg(path: Path, width: int = 96, height: int = 72, seed: int = 0, orientation: int | None = None) -> Path:
    exif = Image.Exif()
    if orientation is not None:
        exif[0x0112] = orientation
    Image.fromarray(_pixels(width, height, seed)).save(path, format="JPEG", quality=90, exif=exif)
    return path


def _truncate(path: Path, keep: float = 0.6) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _folder(tmp_path: Path, n: int = 4) -> Path:
    """img1.jpg .. imgN.jpg: natural order puts img10 last, after img9, where a plain sort would not."""
    folder = tmp_path / "photos"
    folder.mkdir()
    for k in (1, 2, 9, 10)[:n]:
        _jpeg(folder / f"img{k}.jpg", seed=k)
    return folder


# --------------------------------------------------------------------------- predict stops first
def test_truncated_last_photo_stops_predict_before_any_forward(tmp_path, monkeypatch, capsys):
    """The last photo (natural order) is cut short: predict refuses the folder at once, naming it,
    and never runs the model (without the check it scores (img1, img2) and (img1, img9) first)."""
    folder = _folder(tmp_path)
    assert list_images(folder)[-1] == "img10.jpg"
    _truncate(folder / "img10.jpg")
    steps, built = [], []
    original = CoVisModel.predict_step
    monkeypatch.setattr(CoVisModel, "predict_step", lambda self, *a, **k: steps.append(1) or original(self, *a, **k))
    from covis_lightning.model import module as model_module

    original_build = model_module.build_aggregator
    monkeypatch.setattr(model_module, "build_aggregator", lambda *a, **k: built.append(1) or original_build(*a, **k))
    config = {
        "trainer": {"accelerator": "cpu", "devices": 1, "enable_progress_bar": False},
        "model": {"backbone": "tiny", "head": "zero_shot", "layers": "all"},
        "data": {"mode": "pairwise", "image_size": 28, "eval_batch_size": 1},
    }
    (tmp_path / "predict.yaml").write_text(yaml.safe_dump(config))
    out = tmp_path / "pred"
    args = ["predict", "-c", str(tmp_path / "predict.yaml"), f"--data.predict_folder={folder}"]
    with pytest.raises(SystemExit) as exit_info:
        main([*args, f"--model.predict_dir={out}"])
    assert steps == [], f"the model ran {len(steps)} batch(es) before the bad photo was found"
    # found by the CLI's pre-flight, before the model (and a weights download) is built
    assert built == [], "the backbone was built (weights loaded) before the bad photo was found"
    assert not out.exists()  # no output folder, no scores, no pairs.txt
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert exit_info.value.code == 2 and len(errors) == 1, errors
    assert "1 image(s) of 4 cannot be read" in errors[0] and "img10.jpg (image file is truncated" in errors[0]


def test_every_unreadable_photo_is_listed_in_one_error(tmp_path):
    folder = _folder(tmp_path)
    _truncate(folder / "img2.jpg")
    (folder / "notes.png").write_text("meeting notes, not a picture")
    (folder / "empty.jpg").write_bytes(b"")
    with pytest.raises(DataFormatError) as err:
        CoVisionDataModule(predict_folder=str(folder), image_size=28).setup("predict")
    message = str(err.value)
    assert "\n" not in message and "3 image(s) of 6 cannot be read" in message
    assert "img2.jpg (image file is truncated" in message
    assert "notes.png (cannot identify image file" in message
    assert "empty.jpg (empty file (0 bytes))" in message
    for good in ("img1.jpg", "img9.jpg", "img10.jpg"):
        assert good not in message


def test_a_good_folder_of_mixed_sizes_and_orientations_passes_unchanged(tmp_path, caplog):
    folder = tmp_path / "photos"
    folder.mkdir()
    _jpeg(folder / "a.jpg", 96, 72, seed=1)
    _jpeg(folder / "B_portrait.JPG", 72, 96, seed=2)
    _jpeg(folder / "c_sideways.jpeg", 120, 64, seed=3, orientation=6)  # a phone's portrait, stored sideways
    _jpeg(folder / "d_flipped.jpg", 40, 30, seed=4, orientation=8)
    _jpeg(folder / "tiny.jpg", 9, 7, seed=5)  # smaller than one 8x8 block at any draft scale
    Image.fromarray(_pixels(50, 30, 6)).convert("L").save(folder / "gray.png")
    Image.fromarray(_pixels(30, 50, 7)).convert("RGBA").save(folder / "alpha.png")
    Image.fromarray(_pixels(33, 21, 8)).convert("CMYK").save(folder / "cmyk.jpg")
    Image.fromarray(_pixels(40, 40, 9)).save(folder / "scan.tif")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    names = list_images(folder)
    data = CoVisionDataModule(predict_folder=str(folder), image_size=28)
    with caplog.at_level(logging.INFO, logger="covis_lightning.data.reader"):
        data.setup("predict")
    assert [Path(f).name for f in data.datasets["predict"].files] == names and len(names) == 9
    assert f"image folder {folder}: 9 image(s) decode (checked in" in caplog.text
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # read, never rewritten


# --------------------------------------------------------------------------- the check itself
@pytest.mark.parametrize("progressive", [False, True])
@pytest.mark.parametrize("keep", [0.99, 0.5])
def test_a_truncated_jpeg_is_caught_at_draft_scale_as_load_image_refuses_it(tmp_path, progressive, keep):
    buffer = io.BytesIO()
    Image.fromarray(_pixels(640, 480)).save(buffer, format="JPEG", quality=90, progressive=progressive)
    path = tmp_path / "cut.jpg"
    path.write_bytes(buffer.getvalue()[: int(len(buffer.getvalue()) * keep)])
    with pytest.raises(ImageLoadError, match="truncated"):
        load_image(path)
    assert "image file is truncated" in (image_problem(path) or "")


def test_the_decompression_bomb_limit_applies(tmp_path, monkeypatch):
    big = tmp_path / "big.jpg"
    _jpeg(big, 64, 64)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)  # 4096 px > 2 x 1000: a "bomb" at this limit
    with pytest.raises(DataFormatError, match=r"big\.jpg \(refused: Image size \(4096 pixels\) exceeds limit"):
        check_images_decode(tmp_path, ["big.jpg"])


def test_a_photo_over_the_warning_limit_is_read_and_named_in_one_line_of_ours(tmp_path, monkeypatch, caplog):
    # a 108 MP phone photo is over PIL's warning limit (89 MP) and under its refusal limit (2x):
    # predict reads it, and the user reads one WARNING of ours, not PIL's two-line warning
    # per open (the check, then every load of the dataset)
    _jpeg(tmp_path / "phone.jpg", 64, 64)
    _jpeg(tmp_path / "small.jpg", 16, 16)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 3000)  # 4096 px: over 3000, under 2 x 3000
    with pytest.warns() as caught, caplog.at_level(logging.WARNING, logger="covis_lightning.data"):
        check_images_decode(tmp_path, ["phone.jpg", "small.jpg"])
        load_image(tmp_path / "phone.jpg")
        warnings.warn("sentinel", UserWarning, stacklevel=1)  # pytest.warns needs one: only it may be there
    assert [str(w.message) for w in caught] == ["sentinel"]
    said = [r.getMessage() for r in caplog.records if "decompression-bomb" in r.getMessage()]
    assert said == [
        f"1 photo(s) of {tmp_path} have more pixels than PIL's decompression-bomb warning limit "
        "(0.003 MP, PIL.Image.MAX_IMAGE_PIXELS) and are read anyway: phone.jpg (64x64, 0.0041 MP); "
        "a photo over 0.006 MP is refused"
    ]


# --------------------------------------------------------------------------- a file is not a folder
def test_a_file_given_as_the_folder_is_called_a_file_and_a_missing_one_not_found(tmp_path):
    photo = _jpeg(tmp_path / "photo.jpg")
    with pytest.raises(DataFormatError, match=r"photo\.jpg is a file, not a folder of images"):
        list_images(photo)
    with pytest.raises(DataFormatError, match=r"image folder not found: .*nowhere$"):
        list_images(tmp_path / "nowhere")


@pytest.mark.parametrize("given, expected", [("photo.jpg", "is a file, not a folder of images"), ("gone", "not found")])
def test_predict_folder_that_is_a_file_or_missing_is_one_line_from_the_cli(tmp_path, capsys, given, expected):
    _jpeg(tmp_path / "photo.jpg")
    with pytest.raises(SystemExit) as exit_info:
        main(["predict", "--model.backbone=tiny", f"--data.predict_folder={tmp_path / given}"])
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert exit_info.value.code == 2 and len(errors) == 1 and expected in errors[0] and given in errors[0]


def test_home_folder_paths_in_a_config_are_expanded(tmp_path, monkeypatch):
    """'~/photos' and '~/out' written in a YAML file reach no shell: predict reads the photos
    under $HOME and writes there, and no folder named '~' appears in the working folder."""
    home, work = tmp_path / "home", tmp_path / "work"
    work.mkdir()
    home.mkdir()
    _folder(home)  # home/photos
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(work)
    config = {
        "trainer": {"accelerator": "cpu", "devices": 1, "enable_progress_bar": False},
        "model": {"backbone": "tiny", "head": "zero_shot", "layers": "all", "predict_dir": "~/out"},
        "data": {"mode": "pairwise", "image_size": 28, "predict_folder": "~/photos"},
    }
    (work / "predict.yaml").write_text(yaml.safe_dump(config))
    main(["predict", "-c", "predict.yaml"])
    assert (home / "out" / "predict.json").is_file()
    assert not (work / "~").exists()
    # and the datamodule alone (the API) expands its other path settings too
    (home / "split.json").write_text("{}")
    data = CoVisionDataModule(predict_folder="~/photos", split_file="~/split.json", cache_dir="~/cache")
    assert (data.predict_folder, data.split_file, data.cache_dir) == (
        str(home / "photos"),
        str(home / "split.json"),
        str(home / "cache"),
    )
    cross = CoVisionDataModule(
        train_roots=["~/gibson"], test_roots=["~/hm3d"], test_subset="val", test_split_file="~/hm3d_split.json"
    )
    assert cross.test_split_file == str(home / "hm3d_split.json")


def test_a_predict_run_decodes_each_photo_once(tmp_path, monkeypatch):
    """The CLI's pre-flight and the data module's setup both check the folder; the second finds
    every photo already decoded (same path, size and mtime) and decodes none again."""
    from covis_lightning.data import reader

    folder = _folder(tmp_path)
    decoded = []
    original = reader.image_problem
    monkeypatch.setattr(reader, "image_problem", lambda path: decoded.append(Path(path).name) or original(path))
    config = {
        "trainer": {"accelerator": "cpu", "devices": 1, "enable_progress_bar": False},
        "model": {"backbone": "tiny", "head": "zero_shot", "layers": "all"},
        "data": {"mode": "pairwise", "image_size": 28},
    }
    (tmp_path / "predict.yaml").write_text(yaml.safe_dump(config))
    main(
        [
            "predict",
            "-c",
            str(tmp_path / "predict.yaml"),
            f"--data.predict_folder={folder}",
            f"--model.predict_dir={tmp_path / 'out'}",
        ]
    )
    assert sorted(decoded) == sorted(list_images(folder))
    # a photo rewritten since (new size / mtime) is decoded again, and a truncated one refused
    _truncate(folder / "img9.jpg")
    with pytest.raises(DataFormatError, match=r"img9\.jpg \(image file is truncated"):
        check_images_decode(folder, list_images(folder))
    assert decoded.count("img9.jpg") == 2 and decoded.count("img1.jpg") == 1


def test_the_cli_preflight_reads_home_folder_paths_as_the_data_module_does(tmp_path, monkeypatch):
    from covis_lightning.cli import check_inputs_exist
    from covis_lightning.errors import ConfigError

    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "split.json").write_text("{}")
    check_inputs_exist("fit", {"split_file": "~/split.json"}, {})  # found under $HOME
    with pytest.raises(ConfigError, match="no such file"):
        check_inputs_exist("fit", {"split_file": "~/missing.json"}, {})
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "thesis.tex").write_text("a user's own file")
    with pytest.raises(ConfigError, match="holds files that no predict wrote"):
        check_inputs_exist("predict", {}, {"predict_dir": "~/out"})  # predict would replace it
