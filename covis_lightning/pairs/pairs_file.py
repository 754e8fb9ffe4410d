"""pairs.txt: the two-column pair list read by COLMAP's matches_importer and by hloc.

Format: one pair per line, ``name0 name1``, separated by ONE space. Names are image names
exactly as COLMAP's database stores them: the path relative to the image root given to
feature extraction, with forward slashes (``sub/dir/img.jpg``), case preserved.

Names containing whitespace are REFUSED (ValueError naming the file). The format has no
quoting: COLMAP splits each line at the first space and hloc splits on any whitespace,
so ``my photo.jpg`` would silently become a different (missing) image. Rename such files
(e.g. spaces to underscores) before extraction.

Blank lines and lines starting with ``#`` are ignored when reading (COLMAP does the same).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path, PurePosixPath

from covis_lightning.io import atomic_write_text

log = logging.getLogger(__name__)

NamePair = tuple[str, str]


def image_name_problem(name: str) -> str | None:
    """Why ``name`` cannot be an image name in pairs.txt / a COLMAP database, or None.

    pairs.txt is two names per line split at white space, without quoting; a line starting
    with '#' is a comment; COLMAP stores names with forward slashes.
    """
    if not name:
        return "is empty"
    if any(ch.isspace() for ch in name):
        return "contains white space"
    if name.startswith("#"):
        return "starts with '#' (a comment line in pairs.txt)"
    if "\\" in name:
        return "contains a backslash"
    if not name.isprintable():
        return "contains a control character"
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return "is not valid UTF-8"
    return None


def check_image_name(name: str, source: str | os.PathLike | None = None) -> str:
    """Return ``name`` if a pairs file can carry it, else raise ValueError naming ``source``.

    The rule is :func:`image_name_problem`, the same one the folder
    listing applies before predict scores anything.
    """
    where = f" (file {source})" if source is not None else ""
    problem = image_name_problem(name)
    if problem:
        raise ValueError(
            f"image name {name!r}{where} {problem}; the two-column pairs.txt format "
            "(COLMAP matches_importer / hloc) cannot represent it. Rename the file, e.g. "
            "replace spaces with '_'."
        )
    return name


def colmap_image_name(path: str | os.PathLike, image_root: str | os.PathLike) -> str:
    """The name COLMAP's database gives ``path`` when extraction runs on ``image_root``.

    Relative to the root, forward slashes. Raises ValueError if ``path`` is outside the
    root or the name cannot go into a pairs file.
    """
    path, root = Path(path).absolute(), Path(image_root).absolute()
    try:
        rel = path.relative_to(root)
    except ValueError:
        raise ValueError(f"image {path} is not inside the image root {root}") from None
    return check_image_name(PurePosixPath(*rel.parts).as_posix(), path)


def format_pairs(pairs: Iterable[NamePair]) -> str:
    """Validate name pairs and render them as pairs.txt text; a self-pair raises ValueError.

    Unordered duplicates ((a, b) after (b, a) or (a, b)) are dropped, keeping the first,
    because COLMAP would match them once anyway and a pair count must mean pairs tried.
    """
    lines: list[str] = []
    seen: set[frozenset[str]] = set()
    for a, b in pairs:
        check_image_name(a)
        check_image_name(b)
        if a == b:
            raise ValueError(f"pair ({a!r}, {b!r}) pairs an image with itself")
        key = frozenset((a, b))
        if key in seen:
            continue
        seen.add(key)
        lines.append(f"{a} {b}")
    return "".join(line + "\n" for line in lines)


def write_pairs(path: str | os.PathLike, pairs: Iterable[NamePair]) -> int:
    """Write ``pairs`` (name0, name1) to ``path`` atomically; returns the number written."""
    try:
        text = format_pairs(pairs)
    except ValueError as err:
        raise ValueError(f"cannot write pairs file {path}: {err}") from None
    atomic_write_text(path, text)
    return text.count("\n")


def write_index_pairs(path: str | os.PathLike, pairs: Iterable[tuple[int, int]], names: Sequence[str]) -> int:
    """Write index pairs (i, j) as names ``names[i] names[j]``; returns the number written."""
    return write_pairs(path, [(names[i], names[j]) for i, j in pairs])


def read_pairs(path: str | os.PathLike) -> list[NamePair]:
    """Read a two-column pairs file. Raises ValueError naming the file and line on bad rows.

    A UTF-8 byte-order mark (Windows editors write one) and CRLF line ends are accepted: the
    mark would otherwise become part of the first image name."""
    pairs: list[NamePair] = []
    with open(path, encoding="utf-8-sig") as handle:
        for lineno, raw in enumerate(handle, start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            fields = line.split()
            if len(fields) != 2:
                raise ValueError(
                    f"{path}:{lineno}: expected two image names, got {len(fields)} "
                    f"fields in {line!r} (names with spaces are not supported)"
                )
            pairs.append((fields[0], fields[1]))
    return pairs
