"""python -m covis_lightning.analysis RUN_DIR: figures + report.md from saved predictions."""

from __future__ import annotations

import argparse
import logging
import sys

from covis_lightning.analysis.report import analyze_run, backbone_attention_source


def parse_pair(text: str) -> tuple[str, int, int]:
    graph, _, rest = text.rpartition(":")
    graph, _, first = graph.rpartition(":")
    try:
        return graph, int(first), int(rest)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"--attention expects GRAPH:I:J (e.g. Adrian-1/0:0:3), got {text!r}") from err


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m covis_lightning.analysis", description=__doc__)
    parser.add_argument("run_dir", help="run folder holding <stage>/predictions.npz")
    parser.add_argument("--data-root", default=None, help="root that relative view_paths are resolved against")
    parser.add_argument(
        "--graph", action="append", default=None, help="graph name to draw (repeatable); default: largest graphs"
    )
    parser.add_argument("--num-graphs", type=int, default=2, help="how many graphs to draw when --graph is not given")
    parser.add_argument(
        "--attention", type=parse_pair, default=None, metavar="GRAPH:I:J", help="draw attention maps for this pair"
    )
    parser.add_argument("--layer", type=int, default=17, help="backbone layer (1-based) for --attention")
    parser.add_argument("--backbone-preset", default="vggt-1b")
    parser.add_argument("--backbone-weights", default=None, help=".safetensors / .pt / hub id for --attention")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    source = None
    if args.attention is not None:
        from covis_lightning.backbone import build_aggregator, load_aggregator_weights

        backbone = build_aggregator(args.backbone_preset).eval()
        if args.backbone_weights:
            load_aggregator_weights(backbone, args.backbone_weights)
        source = backbone_attention_source(backbone, args.data_root, layer=args.layer)
    try:
        report = analyze_run(
            args.run_dir,
            data_root=args.data_root,
            graphs=args.graph,
            num_graphs=args.num_graphs,
            attention_pair=args.attention,
            attention_layer=args.layer,
            attention_source=source,
        )
    except (FileNotFoundError, ValueError) as err:  # bad input (InputError is a ValueError): one line, no traceback
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {report.page} and {len(report.figures)} figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
