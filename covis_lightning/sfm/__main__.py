"""``python -m covis_lightning.sfm {reconstruct,compare}``: COLMAP on co-visibility pairs.

``reconstruct``: one model from a folder of photos and a pair list (predict's pairs.txt)::

    python -m covis_lightning.sfm reconstruct --images photos/ --pairs pred/photos/pairs.txt --out recon/

``compare``: the supplement's pair-selection experiment (exhaustive, random, Co-VGGT,
retrieval at one budget and policy)::

    python -m covis_lightning.sfm compare --scenes /data/gvgg --scores runs/predict --budget 0.3 --out runs/sfm
    python -m covis_lightning.sfm compare --config experiments/sfm_gibson20.yaml --scores runs/predict

Without a subcommand the options are those of ``compare`` (the tool's earlier form).
``--config`` takes a YAML file whose keys are the long option names (underscores or dashes);
options given on the command line override it. This is a plain argparse tool, not a
LightningCLI.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from covis_lightning.errors import OutputWriteError
from covis_lightning.sfm.colmap import CAMERA_MODES, ColmapOptions
from covis_lightning.sfm.experiment import COMPARE_POLICIES, METHODS, ExperimentConfig, run_experiment
from covis_lightning.sfm.retrieval import DESCRIPTORS, RetrievalConfig
from covis_lightning.sfm.scenes import SCENE_GROUPINGS

SUBCOMMANDS = ("reconstruct", "compare")


def _add_colmap_options(p: argparse.ArgumentParser, hfov_help: str) -> None:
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


def _colmap_options(args: argparse.Namespace) -> ColmapOptions:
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


def build_reconstruct_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m covis_lightning.sfm reconstruct",
        description="One COLMAP model from a folder of photos, matching only the pairs of a pairs file.",
    )
    p.add_argument("--images", required=True, help="the photo folder (top level; the same one predict scored)")
    p.add_argument("--pairs", help="pairs.txt (predict writes one per folder); default: all pairs")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="reuse stages whose inputs are unchanged")
    _add_colmap_options(p, "known horizontal FOV -> focal prior (needs one image size)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logs and COLMAP's own logs")
    return p


def build_parser() -> argparse.ArgumentParser:
    """The ``compare`` subcommand's options."""
    p = argparse.ArgumentParser(
        prog="python -m covis_lightning.sfm compare",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", help="YAML file with defaults for the options below")
    p.add_argument("--scenes", nargs="+", help="Co-VisiON roots, saved_obs folders or photo folders")
    p.add_argument("--scores", help="predict output dir holding {scene}/scores.npy")
    p.add_argument("--out", help="output directory")
    p.add_argument("--budget", type=float, default=0.3, help="pair fraction for every method but exhaustive")
    p.add_argument(
        "--policy",
        nargs="+",
        default=["topk_percent"],
        choices=COMPARE_POLICIES,
        help="selection policy of every method but exhaustive; several give one row each",
    )
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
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


def _apply_config_file(parser: argparse.ArgumentParser, path: str) -> None:
    import yaml

    with open(path, encoding="utf-8") as handle:
        data = yaml.safe_load(handle) or {}
    if not isinstance(data, dict):
        raise SystemExit(f"error: {path}: expected a mapping of option names to values")
    known = {a.dest for a in parser._actions}
    defaults = {}
    for key, value in data.items():
        dest = str(key).replace("-", "_")
        if dest not in known or dest == "config":
            raise SystemExit(f"error: {path}: unknown option {key!r}")
        defaults[dest] = value
    parser.set_defaults(**defaults)


def parse_config(argv: list[str] | None = None) -> tuple[ExperimentConfig, bool]:
    config, args = _parse_compare(argv)
    return config, args.verbose


def _parse_compare(argv: list[str] | None) -> tuple[ExperimentConfig, argparse.Namespace]:
    parser = build_parser()
    first, _ = parser.parse_known_args(argv)
    if first.config:
        _apply_config_file(parser, first.config)
    args = parser.parse_args(argv)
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
    scenes = [args.scenes] if isinstance(args.scenes, str) else list(args.scenes)
    if args.export_scenes and not args.dry_run:
        parser.error("--export-scenes is a --dry-run option")
    config = ExperimentConfig(
        scenes=scenes,
        out=args.out,
        scores=args.scores,
        budget=args.budget,
        policies=[args.policy] if isinstance(args.policy, str) else list(args.policy),
        methods=list(args.methods),
        seed=args.seed,
        max_scenes=args.max_scenes,
        scene_filter=args.scene_filter,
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
        print(f"error: {err}", file=sys.stderr)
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
        print(f"error: {err}", file=sys.stderr)
        return 2
    if not verbose:
        pycolmap.logging.minloglevel = 2  # COLMAP's INFO chatter drowns the progress logs
    return None


def _main_reconstruct(argv: list[str]) -> int:
    from covis_lightning.sfm.reconstruct import format_summary, reconstruct

    args = build_reconstruct_parser().parse_args(argv)
    failed = _setup(args.verbose)
    if failed is not None:
        return failed
    try:
        summary = reconstruct(args.images, args.out, args.pairs, _colmap_options(args), resume=args.resume)
    except (ValueError, FileNotFoundError, OutputWriteError) as err:  # bad input / full disk: one line, no traceback
        print(f"error: {err}", file=sys.stderr)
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
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(config.out)
    print((out / "results.md").read_text())
    print(f"wrote {out / 'results.csv'} and {out / 'results.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "reconstruct":
        return _main_reconstruct(argv[1:])
    if argv and argv[0] == "compare":
        return _main_compare(argv[1:])
    if argv and not argv[0].startswith("-"):
        print(f"error: unknown subcommand {argv[0]!r}; choose from {', '.join(SUBCOMMANDS)}", file=sys.stderr)
        return 2
    return _main_compare(argv)  # the earlier form: compare's options without a subcommand


if __name__ == "__main__":
    sys.exit(main())
