"""Config composition: a YAML file may say ``extends: [base.yaml, ...]`` and state only its differences.

``expand_args`` rewrites a command line so that each ``-c FILE`` becomes ``-c BASE... -c FILE``
(depth first, each file once, paths relative to the file naming them, cycles rejected); the
parser then loads the files in that order, a later file overriding an earlier one, as plain
``-c A -c B`` always does. Problems are one ``ConfigError`` naming the file. ``config_get`` reads
a key of a parsed config node, whatever its kind (dict, jsonargparse Namespace or None).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

from covis_lightning.errors import ConfigError


def _read_extends(path: Path) -> list[str]:
    try:
        content = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"config {path}: not valid YAML ({err})") from None
    if not isinstance(content, dict):
        return []
    extends = content.get("extends") or []
    if isinstance(extends, str):
        extends = [extends]
    if not isinstance(extends, list) or not all(isinstance(e, str) for e in extends):
        raise ConfigError(f"config {path}: 'extends' must be a path or a list of paths, got {extends!r}")
    return extends


def expand_config_file(path: str | os.PathLike) -> list[str]:
    """Config files to load for ``path``, bases first: ``[base1, base2, ..., path]``.

    Depth first over ``extends``; a file reached twice (diamond) is loaded once, at its first
    position, so a later base never re-overrides a value an earlier sibling set.
    """
    order: list[str] = []

    def visit(file: Path, stack: tuple[Path, ...], named_by: Path | None) -> None:
        if not file.is_file():
            where = f" (named in 'extends' of {named_by})" if named_by else ""
            raise ConfigError(f"config file {file} does not exist{where}")
        real = file.resolve()
        if real in stack:
            chain = " -> ".join(str(p) for p in (*stack, real))
            raise ConfigError(f"config 'extends' cycle: {chain}")
        if str(real) in order:
            return
        for base in _read_extends(file):
            visit((file.parent / base), (*stack, real), file)
        order.append(str(real))

    visit(Path(path), (), None)
    return order


def expand_args(args: list[str], subcommands: tuple[str, ...] | None = None) -> list[str]:
    """Replace every ``-c FILE`` / ``--config FILE`` / ``--config=FILE`` by its expansion.

    After the files ``--extends=null`` is added so the printed / saved config carries no
    stale relative paths; the parser must have an ``--extends`` option to take it. With
    ``subcommands`` (a parser whose options follow a subcommand, as LightningCLI's) only a -c
    given after one of them is followed by it.
    """
    out: list[str] = []
    after_subcommand = subcommands is None
    i = 0
    while i < len(args):
        arg = args[i]
        value = None
        if arg in ("-c", "--config") and i + 1 < len(args):
            value, i = args[i + 1], i + 2
        elif arg.startswith("--config="):
            value, i = arg.split("=", 1)[1], i + 1
        else:
            if subcommands is not None and arg in subcommands:
                after_subcommand = True
            out.append(arg)
            i += 1
            continue
        if not Path(value).is_file():  # an inline YAML string or a typo: the parser reports it
            out += ["--config", value]
            continue
        files = expand_config_file(value)
        for file in files:
            out += ["--config", file]
        if after_subcommand and len(files) > 1:
            out.append("--extends=null")
    return out


def config_get(node: Any, key: str, default: Any = None) -> Any:
    """``node[key]`` of a parsed config node that may be a dict, a jsonargparse Namespace or None."""
    if node is None:
        return default
    if isinstance(node, dict):
        return node.get(key, default)
    return getattr(node, key, default)


def add_extends_option(parser: Any) -> None:
    """The ``extends`` key of a config file as a (jsonargparse) parser option: its files are already
    loaded (``expand_args`` puts them first, then sets the key to null), so the parser ignores it."""
    parser.add_argument(
        "--extends",
        type=str | list[str] | None,  # one path, as _read_extends accepts, or a list
        default=None,
        help="Base config files of this config (expanded before parsing; ignored by the parser).",
    )


__all__ = ["expand_config_file", "expand_args", "add_extends_option", "config_get"]
