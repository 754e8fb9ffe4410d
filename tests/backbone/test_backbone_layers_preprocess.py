"""parse_layers, load_image and the three preprocessing modes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from covis_lightning.backbone import (
    ImageLoadError,
    load_image,
    parse_layers,
    preprocess_image,
    preprocess_images,
)


# ------------------------------------------------------------------ parse_layers
@pytest.mark.parametrize(
    "spec,expected",
    [
        ("all", list(range(1, 25))),
        ("24", [24]),
        ("14-24", list(range(14, 25))),
        (7, [7]),
        ([3, "1", "5-6", 3], [1, 3, 5, 6]),
        ("17, 3-4", [3, 4, 17]),
        ((24, 1), [1, 24]),
    ],
)
def test_parse_layers_accepts_the_documented_forms(spec, expected):
    assert parse_layers(spec, 24) == expected


@pytest.mark.parametrize(
    "spec,message",
    [
        ("25-30", r"layer range '25-30' is outside 1..24 for this backbone"),
        (0, r"layer 0 is outside 1..24"),
        ("25", r"'25' is outside 1..24"),
        ("9-3", r"reversed"),
        ("abc", r"'abc' is not 'all'"),
        ([], r"selects no layers"),
        (True, r"not a layer number"),
        ("1-x", r"not a range"),
    ],
)
def test_parse_layers_rejects_bad_specs_naming_spec_and_depth(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_layers(spec, 24)


# -------------------------------------------------------------------- load_image
def test_load_image_converts_modes_and_composites_alpha_on_white(tmp_path):
    rgba = np.zeros((4, 6, 4), dtype=np.uint8)
    rgba[..., 0] = 200
    rgba[:, :3, 3] = 255  # left half opaque red-ish, right half fully transparent
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    img = load_image(tmp_path / "a.png")
    arr = np.asarray(img)
    assert img.mode == "RGB" and img.size == (6, 4)
    assert (arr[:, :3] == [200, 0, 0]).all() and (arr[:, 3:] == 255).all()

    Image.fromarray(np.full((3, 3), 77, np.uint8), "L").save(tmp_path / "g.png")
    assert (np.asarray(load_image(tmp_path / "g.png")) == 77).all()

    la = Image.fromarray(np.stack([np.full((2, 2), 10, np.uint8), np.zeros((2, 2), np.uint8)], -1), "LA")
    la.save(tmp_path / "la.png")
    assert (np.asarray(load_image(tmp_path / "la.png")) == 255).all()  # transparent -> white

    pal = Image.fromarray(np.array([[0, 1]], np.uint8), "P")
    pal.putpalette([10, 20, 30, 40, 50, 60] + [0] * 762)
    pal.save(tmp_path / "p.png")
    assert np.asarray(load_image(tmp_path / "p.png")).tolist() == [[[10, 20, 30], [40, 50, 60]]]

    Image.fromarray(np.full((2, 2), 65535, np.uint16)).save(tmp_path / "16.png")
    assert (np.asarray(load_image(tmp_path / "16.png")) == 255).all()  # not clipped garbage


def test_load_image_errors_name_the_file(tmp_path):
    with pytest.raises(ImageLoadError, match="not found: .*missing.png"):
        load_image(tmp_path / "missing.png")
    (tmp_path / "junk.jpg").write_bytes(b"definitely not an image")
    with pytest.raises(ImageLoadError, match="junk.jpg"):
        load_image(tmp_path / "junk.jpg")
    Image.fromarray(np.random.randint(0, 255, (64, 64, 3), np.uint8)).save(tmp_path / "t.jpg")
    data = (tmp_path / "t.jpg").read_bytes()
    (tmp_path / "t.jpg").write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageLoadError, match="t.jpg") as info:
        load_image(tmp_path / "t.jpg")
    assert isinstance(info.value, ValueError)


# --------------------------------------------------------------- preprocessing
def _photo(w, h, seed=0):
    return Image.fromarray(np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8))


def test_square_mode_black_pads_centrally_then_resizes():
    img = _photo(40, 20)
    out = preprocess_image(img, mode="square", size=28, patch_size=14)
    canvas = Image.new("RGB", (40, 40))
    canvas.paste(img, (0, 10))
    expected = torch.from_numpy(np.asarray(canvas.resize((28, 28), Image.Resampling.BICUBIC)).copy())
    assert out.shape == (3, 28, 28) and out.dtype == torch.float32
    torch.testing.assert_close(out, expected.permute(2, 0, 1).float() / 255)
    assert out[:, :3].max() == 0  # the top band is black padding


def test_crop_mode_matches_the_released_rule():
    # 4:3 landscape at 518 -> 392 x 518.
    assert preprocess_image(_photo(640, 480), mode="crop", size=518).shape == (3, 392, 518)
    # Tall image: width -> 56, height round(100*56/50/14)*14 = 112 -> centre-cropped to 56.
    tall = _photo(50, 100)
    out = preprocess_image(tall, mode="crop", size=56, patch_size=14)
    full = np.asarray(tall.resize((56, 112), Image.Resampling.BICUBIC))
    torch.testing.assert_close(out, torch.from_numpy(full[28:84].copy()).permute(2, 0, 1).float() / 255)


def test_pad_mode_pads_with_white_top_left_half():
    out = preprocess_image(_photo(60, 30), mode="pad", size=56, patch_size=14)
    assert out.shape == (3, 56, 56)
    # Longer side 56, shorter round(30*56/60/14)*14 = 28 -> 14 rows of white on top and bottom.
    assert (out[:, :14] == 1).all() and (out[:, 42:] == 1).all() and (out[:, 14:42] < 1).any()
    portrait = preprocess_image(_photo(30, 60), mode="pad", size=56, patch_size=14)
    assert (portrait[:, :, :14] == 1).all() and (portrait[:, :, 42:] == 1).all()


def test_arrays_match_images_and_bad_input_is_rejected():
    # A smooth image: on noise PIL's 8-bit path clips between its two resize passes.
    yy, xx = np.mgrid[0:21, 0:33]
    arr = np.stack([xx * 7, yy * 11, (xx + yy) * 4], -1).astype(np.uint8)
    img = Image.fromarray(arr)
    from_uint8 = preprocess_image(arr, "square", 28)
    from_float = preprocess_image(arr.astype(np.float32) / 255, "square", 28)
    torch.testing.assert_close(from_uint8, preprocess_image(img, "square", 28), rtol=0, atol=0)
    assert (from_float - from_uint8).abs().max() < 3 / 255  # only 8-bit rounding apart
    with pytest.raises(ValueError, match="HxWx3"):
        preprocess_image(np.zeros((4, 4)), "square", 28)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        preprocess_image(np.full((4, 4, 3), 2.0), "square", 28)
    with pytest.raises(ValueError, match="not one of"):
        preprocess_image(img, "stretch", 28)
    with pytest.raises(ValueError, match="multiple of the patch size"):
        preprocess_image(img, "square", 30)


def test_preprocess_images_pads_mixed_crop_shapes_with_white(tmp_path, caplog):
    _photo(56, 28).save(tmp_path / "wide.png")
    batch = preprocess_images([tmp_path / "wide.png", _photo(56, 56)], mode="crop", size=56)
    assert batch.shape == (2, 3, 56, 56)
    assert (batch[0, :, :14] == 1).all() and (batch[0, :, 42:] == 1).all()
    assert "different shapes" in caplog.text
    square = preprocess_images([_photo(10, 20), _photo(30, 20)], mode="square", size=28)
    assert square.shape == (2, 3, 28, 28)


@pytest.mark.parametrize("fmt", ["PNG", "JPEG"])
def test_load_image_applies_exif_orientation(tmp_path, fmt):
    """A photo stored sideways with Orientation=6 ("rotate 90 CW to view") loads upright."""
    rng = np.random.default_rng(0)
    upright = np.kron(rng.integers(0, 256, (5, 8, 3), dtype=np.uint8), np.ones((8, 8, 1), np.uint8))  # 40x64
    stored = np.ascontiguousarray(np.rot90(upright, 1))  # what the phone wrote: 64x40
    exif = Image.Exif()
    exif[0x0112] = 6
    suffix = ".png" if fmt == "PNG" else ".jpg"
    Image.fromarray(stored).save(tmp_path / f"tagged{suffix}", format=fmt, exif=exif, quality=100)
    Image.fromarray(stored).save(tmp_path / f"plain{suffix}", format=fmt, quality=100)
    tagged = np.asarray(load_image(tmp_path / f"tagged{suffix}"), dtype=np.float64)
    assert tagged.shape == upright.shape  # 40 rows x 64 columns: upright
    tolerance = 0 if fmt == "PNG" else 15.0  # JPEG chroma loss; a wrong turn is ~80
    assert np.abs(tagged - upright).mean() <= tolerance
    assert np.asarray(load_image(tmp_path / f"plain{suffix}")).shape == stored.shape  # no tag: as stored
