"""``python -m covis_lightning.sfm {reconstruct,compare}``: COLMAP on co-visibility pairs.

``reconstruct``: one model from a folder of photos and a pair list (predict's pairs.txt)::

    python -m covis_lightning.sfm reconstruct --images photos/ --pairs pred/photos/pairs.txt --out recon/

``compare``: the supplement's pair-selection experiment (exhaustive, random, Co-VGGT,
retrieval at one budget and policy)::

    python -m covis_lightning.sfm compare --scenes /data/gvgg --scores runs/predict --budget 0.3 --out runs/sfm
    python -m covis_lightning.sfm compare --config experiments/sfm_gibson20.yaml --scores runs/predict

Without a subcommand the options are those of ``compare`` (the tool's earlier form).
Both parsers are jsonargparse parsers, with the main CLI's habits: ``-c`` / ``--config`` takes a
YAML file whose keys are the long option names (underscores or dashes; ``extends: [base.yaml]``
as in the main CLI), options after it override it, ``--print_config`` shows the result; a
problem with an option is jsonargparse's usage and ``error:`` line (exit status 2), and bad
input found while running is one ``covis_lightning.sfm: error:`` line (exit status 2).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from jsonargparse import ActionConfigFile, ArgumentParser, DefaultHelpFormatter

from covis_lightning.config_files import add_extends_option, expand_args
from covis_lightning.errors import OutputWriteError
from covis_lightning.sfm.colmap import CAMERA_MODES, ColmapOptions
from covis_lightning.sfm.experiment import COMPARE_POLICIES, METHODS, ExperimentConfig, run_experiment
from covis_lightning.sfm.retrieval import DESCRIPTORS, RetrievalConfig
from covis_lightning.sfm.scenes import SCENE_GROUPINGS

SUBCOMMANDS = ("reconstruct", "compare")
PROG = "python -m covis_lightning.sfm"


class _HelpFormatter(DefaultHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """jsonargparse's help (types and defaults) with the description's own line breaks."""


def _parser(subcommand: str, description: str) -> ArgumentParser:
    """A parser taking ``-c FILE`` (keys = the long option names) like the main CLI."""
    p = ArgumentParser(prog=f"{PROG} {subcommand}", description=description, formatter_class=_HelpFormatter)
    p.add_argument(
        "-c", "--config", action=ActionConfigFile, help="YAML file of the options below (options after it win)"
    )
    add_extends_option(p)
    return p


def _add_colmap_options(p: ArgumentParser, hfov_help: str) -> None:
    g = p.add_argument_group("COLMAP")
    g.add_argument(
        "--camera-mode",
        default="auto",
        choices=CAMERA_MODES,
        help="auto: one shared camera when every image has one size and EXIF camera, else one per image",
    )
    g.add_argument("--camera-model", default="SIMPLE_RADIAL")
    g.add_argument("--hfov-deg", type=float, help=hfov_help)
    g.add_argument("--max-image-size", type=int, default=3200)
    g.add_argument("--max-num-features", type=int, default=8192)
    g.add_argument("--min-num-inliers", type=int, default=15)
    g.add_argument("--min-model-size", type=int, default=3)
    g.add_argument("--num-threads", type=int, default=-1)


def _colmap_options(args: Any) -> ColmapOptions:
    return ColmapOptions(
        camera_mode=args.camera_mode,
        camera_model=args.camera_model,
        hfov_deg=args.hfov_deg,
        max_image_size=args.max_image_size,
        max_num_features=args.max_num_features,
        min_num_inliers=args.min_num_inliers,
        min_model_size=args.min_model_size,
        num_threads=args.num_threads,
        seed=args.seed,
    )


def build_reconstruct_parser() -> ArgumentParser:
    p = _parser("reconstruct", "One COLMAP model from a folder of photos, matching only the pairs of a pairs file.")
    p.add_argument("--images", required=True, help="the photo folder (top level; the same one predict scored)")
    p.add_argument("--pairs", help="pairs.txt (predict writes one per folder); default: all pairs")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="reuse stages whose inputs are unchanged")
    _add_colmap_options(p, "known horizontal FOV -> focal prior (needs one image size)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logs and COLMAP's own logs")
    return p


def build_parser() -> ArgumentParser:
    """The ``compare`` subcommand's options."""
    p = _parser("compare", __doc__ or "")
    p.add_argument("--scenes", nargs="+", help="Co-VisiON roots, saved_obs folders or photo folders")
    p.add_argument("--scores", help="predict output dir holding {scene}/scores.npy")
    p.add_argument("--out", help="output directory")
    p.add_argument("--budget", type=float, default=0.3, help="pair fraction for every method but exhaustive")
    p.add_argument(
        "--policy",
        nargs="+",
        default=["topk_percent"],
        help=f"selection policy of every method but exhaustive (any of {', '.join(COMPARE_POLICIES)}); "
        "several give one row each",
    )
    p.add_argument("--methods", nargs="+", default=list(METHODS), help=f"any of {', '.join(METHODS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-scenes", type=int)
    p.add_argument("--scene-filter", nargs="+", help="base scene names (e.g. Sumas) or scene names")
    p.add_argument(
        "--scene-grouping",
        default="graph",
        choices=SCENE_GROUPINGS,
        help="graph: one scene per Co-VisiON graph; floor: all views of a floor (its graphs' views, de-duplicated)",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="print the scene list and image counts, run nothing (no pycolmap needed)",
    )
    p.add_argument(
        "--export-scenes",
        metavar="DIR",
        help="with --dry-run: write each scene as a photo folder DIR/<scene> (links) for predict and compare",
    )
    p.add_argument("--resume", action="store_true", help="reuse stages whose inputs are unchanged")
    _add_colmap_options(p, "known horizontal FOV -> focal prior (Co-VisiON: 90)")
    g = p.add_argument_group("retrieval baseline")
    g.add_argument(
        "--retrieval",
        default="auto",
        choices=DESCRIPTORS,
        help="auto = backbone when --backbone-weights is given, else colour_hist",
    )
    g.add_argument("--backbone-preset", default="vggt-1b")
    g.add_argument("--backbone-weights")
    g.add_argument("--backbone-layer", type=int)
    g.add_argument("--retrieval-image-size", type=int, default=518)
    p.add_argument("-v", "--verbose", action="store_true", help="debug logs and COLMAP's own logs")
    return p


def _listed(parser: ArgumentParser, args: Any, key: str, choices: tuple[str, ...] | None = None) -> list[str]:
    """A several-valued option as a list (in a YAML file one value may stand alone), each one checked."""
    value = args[key]
    values = [value] if isinstance(value, str) else list(value)
    bad = [v for v in values if choices is not None and v not in choices]
    if bad:
        parser.error(f"--{key.replace('_', '-')}: invalid choice {bad[0]!r} (choose from {', '.join(choices or ())})")
    return values


def parse_config(argv: list[str] | None = None) -> tuple[ExperimentConfig, bool]:
    config, args = _parse_compare(argv)
    return config, args.verbose


def _parse_compare(argv: list[str] | None) -> tuple[ExperimentConfig, Any]:
    parser = build_parser()
    args = parser.parse_args(expand_args(list(sys.argv[1:] if argv is None else argv)))
    if not args.scenes or not args.out:
        parser.error("--scenes and --out are required (on the command line or in --config)")
    colmap = _colmap_options(args)
    retrieval = RetrievalConfig(
        descriptor=args.retrieval,
        backbone_preset=args.backbone_preset,
        backbone_weights=args.backbone_weights,
        backbone_layer=args.backbone_layer,
        image_size=args.retrieval_image_size,
    )
    if args.export_scenes and not args.dry_run:
        parser.error("--export-scenes is a --dry-run option")
    config = ExperimentConfig(
        scenes=_listed(parser, args, "scenes"),
        out=args.out,
        scores=args.scores,
        budget=args.budget,
        policies=_listed(parser, args, "policy", COMPARE_POLICIES),
        methods=_listed(parser, args, "methods", METHODS),
        seed=args.seed,
        max_scenes=args.max_scenes,
        scene_filter=_listed(parser, args, "scene_filter") if args.scene_filter else None,
        scene_grouping=args.scene_grouping,
        resume=args.resume,
        colmap=colmap,
        retrieval=retrieval,
    )
    return config, args


def _dry_run(config: ExperimentConfig, export: str | None) -> int:
    """The scenes compare would reconstruct, with their image counts; optionally exported."""
    from covis_lightning.sfm.experiment import select_scenes
    from covis_lightning.sfm.scenes import export_scenes, scene_table

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        scenes = select_scenes(config)
    except (ValueError, FileNotFoundError) as err:
        _print_error(err)
        return 2
    print(f"scene grouping: {config.scene_grouping}")
    print(scene_table(scenes))
    if export:
        folders = export_scenes(scenes, export)
        print(f"exported {len(folders)} scene folders under {export}")
    return 0


def _setup(verbose: bool) -> int | None:
    """Logging and pycolmap; returns an exit code when pycolmap is missing."""
    from covis_lightning.sfm.colmap import import_pycolmap

    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        pycolmap = import_pycolmap()
    except ImportError as err:
        _print_error(err)
        return 2
    if not verbose:
        pycolmap.logging.minloglevel = 2  # COLMAP's INFO chatter drowns the progress logs
    return None


def _main_reconstruct(argv: list[str]) -> int:
    from covis_lightning.sfm.reconstruct import format_summary, reconstruct

    args = build_reconstruct_parser().parse_args(expand_args(argv))
    failed = _setup(args.verbose)
    if failed is not None:
        return failed
    try:
        summary = reconstruct(args.images, args.out, args.pairs, _colmap_options(args), resume=args.resume)
    except (ValueError, FileNotFoundError, OutputWriteError) as err:  # bad input / full disk: one line, no traceback
        _print_error(err)
        return 2
    print(format_summary(summary))
    return 0 if summary["model"] else 1


def _main_compare(argv: list[str]) -> int:
    config, args = _parse_compare(argv)
    if args.dry_run:
        return _dry_run(config, args.export_scenes)
    verbose = args.verbose
    failed = _setup(verbose)
    if failed is not None:
        return failed
    try:
        run_experiment(config)
    except (ValueError, FileNotFoundError, OutputWriteError) as err:
        _print_error(err)
        return 2
    out = Path(config.out)
    print((out / "results.md").read_text())
    print(f"wrote {out / 'results.csv'} and {out / 'results.md'}")
    return 0


def _print_error(err: BaseException) -> None:
    """Bad input found while running: one line naming it, as ``python -m covis_lightning`` prints it."""
    print(f"covis_lightning.sfm: error: {err}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "reconstruct":
        return _main_reconstruct(argv[1:])
    if argv and argv[0] == "compare":
        return _main_compare(argv[1:])
    if argv and not argv[0].startswith("-"):
        _print_error(ValueError(f"unknown subcommand {argv[0]!r}; choose from {', '.join(SUBCOMMANDS)}"))
        return 2
    return _main_compare(argv)  # the earlier form: compare's options without a subcommand


if __name__ == "__main__":
    sys.exit(main())
