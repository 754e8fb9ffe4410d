"""Image loading and the three VGGT preprocessing modes.

Modes (see docs/specs vggt_aggregator.md), for a target ``size`` (518 for VGGT-1B):

- ``"square"`` (Co-VGGT research code, always used in multiview): black-pad the image
  centrally to a square, then resize (bicubic) to ``size x size``.
- ``"crop"`` (default of the released VGGT loader): width -> ``size``, height ->
  ``round(h * size / w / patch) * patch`` (bicubic); centre-crop rows to ``size`` if taller.
- ``"pad"``: longer side -> ``size``, shorter side rounded to a multiple of ``patch``;
  pad with 1.0 (white) to ``size x size``, ``pad // 2`` on top/left.

Resizing uses PIL bicubic on 8-bit RGB exactly like the released loader. Float arrays
are resized per channel in PIL's 32-bit float mode so no precision is lost to uint8.
"""

from __future__ import annotations

import contextlib
import logging
import os
import warnings
from collections.abc import Iterator, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image, ImageOps, UnidentifiedImageError

from covis_lightning.errors import ImageLoadError

logger = logging.getLogger(__name__)

MODES = ("square", "crop", "pad")
ImageLike = Image.Image | np.ndarray


def _composite_on_white(img: Image.Image) -> Image.Image:
    rgba = img.convert("RGBA")
    background = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
    return Image.alpha_composite(background, rgba).convert("RGB")


def to_rgb(img: Image.Image) -> Image.Image:
    """Convert any PIL mode to RGB; transparent pixels become white (as the released loader)."""
    if img.mode == "RGB":
        return img
    if img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info):
        return _composite_on_white(img)
    if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        # 16-bit / 32-bit grayscale: PIL's convert("RGB") clips at 255; scale the range instead.
        arr = np.asarray(img, dtype=np.float64)
        peak = 65535.0 if img.mode.startswith("I;16") or arr.max(initial=0) > 255 else 255.0
        if img.mode == "F" and arr.max(initial=0) <= 1.0:
            peak = 1.0
        gray = np.clip(np.rint(arr / peak * 255.0), 0, 255).astype(np.uint8)
        return Image.fromarray(gray, mode="L").convert("RGB")
    return img.convert("RGB")


@contextlib.contextmanager
def large_photo_warning_quiet() -> Iterator[None]:
    """PIL's two-line DecompressionBombWarning silenced while photos are opened: the folder
    check says it once, in one line of ours (``data.reader.warn_large_photos``). PIL's limits
    stay: a photo over twice ``Image.MAX_IMAGE_PIXELS`` is still refused (DecompressionBombError)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        yield


def is_over_warning_limit(width: int, height: int) -> bool:
    """Whether PIL warns on a photo of this size (more pixels than ``Image.MAX_IMAGE_PIXELS``)."""
    limit = Image.MAX_IMAGE_PIXELS
    return limit is not None and width * height > limit


def load_image(path: str | os.PathLike) -> Image.Image:
    """Read an image file fully and return it as RGB.

    RGBA / LA / transparent palette images are composited on white; grayscale and palette
    images are converted. Raises ``ImageLoadError`` naming the file when it is missing,
    not an image, truncated or corrupt.

    EXIF orientation IS applied (``ImageOps.exif_transpose``): a phone photo stored sideways
    with an "Orientation: rotate 90" tag is scored upright, as every viewer shows it, so a
    rotated copy of a photo scores like its twin. (The released VGGT loader ignores the
    tag; Co-VisiON renders carry none, so training data is unaffected. COLMAP reads the
    stored pixels without the tag: docs/sfm.md.)
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ImageLoadError(f"image file not found: {path}")
    try:
        with large_photo_warning_quiet(), Image.open(path) as img:
            img.load()  # force decoding now so truncation errors surface here, with the name
            return to_rgb(ImageOps.exif_transpose(img))
    except Image.DecompressionBombError as exc:  # a tiny file claiming gigapixels: refused before decoding
        raise ImageLoadError(f"refused image file {path}: {exc}") from None
    except UnidentifiedImageError:
        raise ImageLoadError(f"not a readable image file: {path}") from None
    except (OSError, SyntaxError, ValueError) as exc:  # truncated / corrupt data
        raise ImageLoadError(f"corrupt or truncated image file {path}: {exc}") from exc


# Asked of PIL's JPEG decoder by ``image_problem``: the smallest DCT scale (1/8) for any photo
# wider than 64 px. libjpeg still entropy-decodes the whole stream at that scale, so a
# truncated or corrupt JPEG raises just as a full decode does (tests/data/test_photo_precheck.py).
_CHECK_DRAFT_SIZE = (8, 8)


def image_problem(path: str | os.PathLike) -> str | None:
    """Why :func:`load_image` would refuse this file, as a short phrase, or None if it decodes.

    Cheap enough to run on every photo of a folder before any inference: a JPEG is decoded at
    1/8 scale (``Image.draft``; every byte of the stream is still read and checked), other
    formats fully. The decompression-bomb limit (``Image.MAX_IMAGE_PIXELS``) applies as in
    ``load_image``: it is checked when the file is opened, before any pixel is decoded.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        return "not found"
    if os.path.getsize(path) == 0:
        return "empty file (0 bytes)"
    try:
        with large_photo_warning_quiet(), Image.open(path) as img:
            img.draft("RGB", _CHECK_DRAFT_SIZE)  # a no-op for formats other than JPEG
            img.load()
            to_rgb(ImageOps.exif_transpose(img))  # what load_image does next, at the small scale
    except Image.DecompressionBombError as exc:
        return f"refused: {exc}"
    except UnidentifiedImageError:
        return "cannot identify image file (not an image, or a format PIL cannot read)"
    except Exception as exc:  # OSError "image file is truncated", SyntaxError, ValueError, a plugin's own
        return str(exc) or type(exc).__name__
    return None


def _resize(image: ImageLike, width: int, height: int) -> torch.Tensor:
    """Bicubic resize to (height, width); returns float [3, height, width] in [0, 1]."""
    if isinstance(image, Image.Image):
        arr = np.asarray(image.resize((width, height), Image.Resampling.BICUBIC), dtype=np.uint8)
        return torch.from_numpy(arr.copy()).permute(2, 0, 1).float().div_(255.0)
    channels = [
        np.asarray(
            Image.fromarray(np.ascontiguousarray(image[:, :, c], dtype=np.float32), mode="F").resize(
                (width, height), Image.Resampling.BICUBIC
            )
        )
        for c in range(3)
    ]
    return torch.from_numpy(np.stack(channels, axis=0)).clamp_(0.0, 1.0)


def _as_image(image: ImageLike) -> ImageLike:
    """Validate an input: a PIL image (any mode) or an HxWx3 uint8 / float-in-[0,1] array."""
    if isinstance(image, Image.Image):
        return to_rgb(image)
    if isinstance(image, torch.Tensor):
        image = image.detach().cpu().numpy()
    if not isinstance(image, np.ndarray):
        raise TypeError(f"expected a PIL image or an HxWx3 array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image array must be HxWx3, got shape {tuple(image.shape)}")
    if image.dtype == np.uint8:
        return Image.fromarray(image, mode="RGB")
    if np.issubdtype(image.dtype, np.floating):
        if not np.isfinite(image).all() or image.min() < 0.0 or image.max() > 1.0:
            raise ValueError("float image array must hold finite values in [0, 1]")
        return image.astype(np.float32, copy=False)
    raise ValueError(f"image array must be uint8 or float in [0, 1], got dtype {image.dtype}")


def _size_of(image: ImageLike) -> tuple[int, int]:
    """(width, height)"""
    if isinstance(image, Image.Image):
        return image.size
    return image.shape[1], image.shape[0]


def _pad_square_black(image: ImageLike) -> ImageLike:
    width, height = _size_of(image)
    side = max(width, height)
    left, top = (side - width) // 2, (side - height) // 2
    if isinstance(image, Image.Image):
        canvas = Image.new("RGB", (side, side), (0, 0, 0))
        canvas.paste(image, (left, top))
        return canvas
    array = np.zeros((side, side, 3), dtype=np.float32)
    array[top : top + height, left : left + width] = image
    return array


def preprocess_image(image: ImageLike, mode: str = "square", size: int = 518, patch_size: int = 14) -> torch.Tensor:
    """One image -> float tensor [3, H, W] in [0, 1] with H, W multiples of ``patch_size``.

    ``square`` and ``pad`` give ``size x size``; ``crop`` gives ``H' x size`` with
    ``H' <= size``. See the module docstring for the exact rules.
    """
    if mode not in MODES:
        raise ValueError(f"preprocess mode {mode!r} is not one of {MODES}")
    if size % patch_size != 0 or size <= 0:
        raise ValueError(f"target size {size} is not a positive multiple of the patch size {patch_size}")
    image = _as_image(image)
    width, height = _size_of(image)
    if width < 1 or height < 1:
        raise ValueError(f"image has an empty size {width}x{height}")

    if mode == "square":
        return _resize(_pad_square_black(image), size, size)

    # Python's round() (banker's rounding) on purpose: it is what the released loader uses.
    if mode == "crop" or width >= height:
        new_width = size
        new_height = round(height * (new_width / width) / patch_size) * patch_size
    else:
        new_height = size
        new_width = round(width * (new_height / height) / patch_size) * patch_size
    if new_width < patch_size or new_height < patch_size:
        raise ValueError(
            f"image of {width}x{height} is too elongated for mode {mode!r} at size {size}: "
            f"it would become {new_width}x{new_height}"
        )
    tensor = _resize(image, new_width, new_height)
    if mode == "crop":
        if new_height > size:
            start = (new_height - size) // 2
            tensor = tensor[:, start : start + size, :].contiguous()
        return tensor
    pad_h, pad_w = size - tensor.shape[1], size - tensor.shape[2]
    if pad_h > 0 or pad_w > 0:
        top, left = pad_h // 2, pad_w // 2
        tensor = F.pad(tensor, (left, pad_w - left, top, pad_h - top), mode="constant", value=1.0)
    return tensor


def preprocess_images(
    images: Sequence[ImageLike | str | os.PathLike],
    mode: str = "square",
    size: int = 518,
    patch_size: int = 14,
) -> torch.Tensor:
    """Several images (PIL, arrays or file paths) -> [S, 3, H, W].

    In ``crop`` mode images of different aspect ratios give different heights; like the
    released loader they are then padded with 1.0 (white) to the largest height/width,
    ``pad // 2`` on top/left, and a warning is logged.
    """
    if len(images) == 0:
        raise ValueError("preprocess_images got no images")
    tensors = [
        preprocess_image(load_image(item) if isinstance(item, (str, os.PathLike)) else item, mode, size, patch_size)
        for item in images
    ]
    shapes = {tuple(t.shape[1:]) for t in tensors}
    if len(shapes) > 1:
        max_h = max(h for h, _ in shapes)
        max_w = max(w for _, w in shapes)
        logger.warning(
            "images have different shapes %s after %r preprocessing; padding with white to %dx%d",
            sorted(shapes),
            mode,
            max_h,
            max_w,
        )
        padded = []
        for t in tensors:
            pad_h, pad_w = max_h - t.shape[1], max_w - t.shape[2]
            top, left = pad_h // 2, pad_w // 2
            padded.append(F.pad(t, (left, pad_w - left, top, pad_h - top), mode="constant", value=1.0))
        tensors = padded
    return torch.stack(tensors)
