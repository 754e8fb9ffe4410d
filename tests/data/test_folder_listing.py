"""One folder listing (data.reader.list_images) for predict and sfm: order, extensions,
top level only, hidden / AppleDouble files, links, and names pairs.txt cannot hold."""

from __future__ import annotations

import logging
import os

import pytest
from PIL import Image

from covis_lightning.data import CoVisionDataModule
from covis_lightning.data.reader import image_sort_key, list_images
from covis_lightning.errors import DataFormatError
from covis_lightning.sfm.scenes import discover_scenes


def _photo(path, size=(12, 8)):
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, (90, 20, 200)).save(path, format="PNG" if path.suffix.lower() == ".png" else "JPEG")


def _folder(tmp_path):
    photos = tmp_path / "photos"
    for name in ["B.jpg", "a.jpg", "img10.JPG", "img2.jpeg", "c.PNG", "._a.jpg", ".hidden.jpg", "sub/d.jpg"]:
        _photo(photos / name)
    (photos / "notes.txt").write_text("not an image")
    (photos / "x.webp").write_bytes(b"RIFF")
    os.symlink(photos / "a.jpg", photos / "link.jpg")
    return photos


EXPECTED = ["a.jpg", "B.jpg", "c.PNG", "img2.jpeg", "img10.JPG", "link.jpg"]


def test_one_order_and_policy(tmp_path, caplog):
    photos = _folder(tmp_path)
    with caplog.at_level(logging.INFO, logger="covis_lightning.data.reader"):
        assert list_images(photos) == EXPECTED
    assert "x.webp" in caplog.text and "1 subfolder(s) not searched" in caplog.text
    assert sorted(["img10.jpg", "img9.jpg", "Img1.jpg"], key=image_sort_key) == ["Img1.jpg", "img9.jpg", "img10.jpg"]


def test_predict_and_sfm_list_the_same_images_in_the_same_order(tmp_path):
    photos = _folder(tmp_path)
    data = CoVisionDataModule(predict_folder=str(photos), image_size=28)
    data.setup("predict")
    assert [os.path.basename(f) for f in data.datasets["predict"].files] == EXPECTED
    (scene,) = discover_scenes([photos])
    assert list(scene.image_names) == EXPECTED and scene.name == "photos"


def test_unusable_names_refused_together_before_any_inference(tmp_path):
    photos = _folder(tmp_path)
    _photo(photos / "my photo.jpg")
    _photo(photos / "#3.jpg")
    os.symlink(photos / "gone.jpg", photos / "broken.jpg")
    with pytest.raises(DataFormatError) as err:
        CoVisionDataModule(predict_folder=str(photos), image_size=28).setup("predict")
    message = str(err.value)
    assert str(photos) in message and "3 file(s)" in message
    for name in ("'my photo.jpg' (contains white space)", "'#3.jpg' (starts with '#'", "'broken.jpg' (a broken link"):
        assert name in message
    with pytest.raises(DataFormatError, match="my photo.jpg"):
        discover_scenes([photos])


def test_too_few_images_and_missing_folder(tmp_path):
    _photo(tmp_path / "one" / "a.jpg")
    with pytest.raises(DataFormatError, match="at least 2 images.*found 1"):
        list_images(tmp_path / "one")
    with pytest.raises(DataFormatError, match="not found"):
        list_images(tmp_path / "nowhere")


def test_dot_folder_gets_the_same_name_in_predict_and_sfm(tmp_path, monkeypatch):
    photos = _folder(tmp_path)
    monkeypatch.chdir(photos)
    data = CoVisionDataModule(predict_folder=".", image_size=28)
    data.setup("predict")
    (scene,) = discover_scenes(["."])
    assert data.datasets["predict"].name == scene.name == "photos"
