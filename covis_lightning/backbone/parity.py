"""Layer-by-layer parity check of our aggregator against the released VGGT Aggregator.

Both modules get the SAME random weights (every parameter drawn away from its init, so
an identity LayerScale or a zero bias cannot hide a difference). The weights are ours,
loaded into the released module with ``strict=True``. Both then run on the same images
and every layer's output is compared, in float32 and float64.

    python -m covis_lightning.backbone.parity --vggt-src PATH [--configs tiny,vggt-1b-depth2]
        [--dtype float32 float64] [--tolerance 1e-4] [--tolerance-fp64 1e-10]

PATH is a directory that contains the ``vggt`` package: a clone of facebookresearch/vggt,
or the site-packages folder of ``pip install vggt``. Without it ``vggt`` is imported from
the environment. The released code is only imported at run time. It is never part of
this repository. Exit code: 0 when every layer is under the tolerance, 1 otherwise, and
2 when the comparison cannot run (import failure, key mismatch).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from .aggregator import PRESETS, Aggregator, build_aggregator
from .weights import state_dict_mismatches

DTYPES = {"float32": torch.float32, "float64": torch.float64}
DEFAULT_TOLERANCES = {torch.float32: 1e-4, torch.float64: 1e-10}
# Our constructor arguments that the released Aggregator takes under the same name.
SHARED_ARGS = (
    "img_size",
    "patch_size",
    "embed_dim",
    "depth",
    "num_heads",
    "mlp_ratio",
    "num_register_tokens",
    "qkv_bias",
    "proj_bias",
    "ffn_bias",
    "qk_norm",
    "rope_freq",
    "init_values",
    "aa_order",
    "aa_block_size",
    "patch_embed",
)
# Runtime-only arguments of ours. They do not change the math, so they have no released
# counterpart. (The bf16 backbone is a method, Aggregator.set_precision, never called here:
# parity always compares fp32 / fp64 builds.)
RUNTIME_ARGS = ("gradient_checkpointing",)


class ParityError(RuntimeError):
    """The comparison cannot run: released code missing, weights or outputs do not line up."""


@dataclass(frozen=True)
class ParityConfig:
    """One configuration to compare: our preset + overrides and the input batch."""

    name: str
    preset: str
    overrides: dict = field(default_factory=dict)
    batch: int = 2
    frames: int = 3
    height: int = 56
    width: int = 70  # non-square, and != img_size: exercises pos-embed interpolation
    seed: int = 0

    def our_config(self) -> dict:
        """Every constructor argument of our Aggregator, defaults filled in."""
        bound = inspect.signature(Aggregator).bind(**{**PRESETS[self.preset], **self.overrides})
        bound.apply_defaults()
        return dict(bound.arguments)


CONFIGS = {
    c.name: c
    for c in (
        ParityConfig("tiny", "tiny", seed=1),
        ParityConfig("tiny-global-first", "tiny", dict(aa_order=("global", "frame")), seed=2),
        ParityConfig("tiny-aa-block2", "tiny", dict(aa_block_size=2), seed=3),
        ParityConfig(
            "tiny-global-first-aa-block2", "tiny", dict(aa_order=("global", "frame"), aa_block_size=2), seed=4
        ),
        # The real DINOv2 ViT-L/14-reg stage (24 blocks), 37x37 pos-embed -> 4x5 grid.
        ParityConfig("vggt-1b-depth2", "vggt-1b", dict(depth=2), seed=5),
    )
}


@dataclass(frozen=True)
class LayerDiff:
    """Difference of one layer's output [B, S, P, 2C]: ||a-b|| / ||b|| and max |a-b|."""

    layer: int  # 1-based, = released output_list[layer - 1]
    rel_err: float
    max_abs: float

    def within(self, tolerance: float) -> bool:
        return self.rel_err < tolerance  # NaN fails too


@dataclass
class ConfigResult:
    """Per-dtype layer differences of one configuration, plus what was compared."""

    config: ParityConfig
    released_kwargs: dict
    num_params: int
    diffs: dict  # torch.dtype -> list[LayerDiff]


# ------------------------------------------------------------------ released code
def import_released_aggregator(vggt_src: str | None = None) -> type:
    """``vggt.models.aggregator.Aggregator`` from ``vggt_src`` or from the environment.

    Raises ParityError naming the path and what was missing. The path goes first on
    sys.path, so it takes precedence over an installed ``vggt``. The imported file is
    then checked to come from that path.
    """
    where = "the environment (no --vggt-src given)"
    if vggt_src is not None:
        src = Path(vggt_src).expanduser().resolve()
        where = str(src)
        if not (src / "vggt").is_dir():
            hint = " (it looks like the package itself: pass its parent)" if (src / "models").is_dir() else ""
            raise ParityError(f"--vggt-src {src}: no 'vggt' package directory in it{hint}")
        sys.path.insert(0, str(src))
    try:
        module = importlib.import_module("vggt.models.aggregator")
    except Exception as exc:  # a missing dependency, or released code broken in this environment
        raise ParityError(f"cannot import vggt.models.aggregator from {where}: {type(exc).__name__}: {exc}") from None
    if vggt_src is not None and src not in Path(module.__file__ or "").resolve().parents:
        raise ParityError(f"vggt was already imported from {module.__file__}, not from {src}")
    if not hasattr(module, "Aggregator"):
        raise ParityError(f"{module.__file__} defines no Aggregator")
    return module.Aggregator


def released_kwargs(our_config: dict, released_cls: Callable[..., nn.Module]) -> dict:
    """The released Aggregator's constructor arguments for one of our configs.

    The names are shared one to one (see SHARED_ARGS). A config the released code cannot
    express, such as a custom DINOv2 size (``patch_embed_dims``), is refused rather than
    compared against something else.
    """
    if our_config.get("patch_embed_dims") is not None:
        raise ParityError(
            "patch_embed_dims has no released counterpart (the released code only has fixed DINOv2 sizes)"
        )
    accepted = inspect.signature(released_cls).parameters
    missing = [name for name in SHARED_ARGS if name not in accepted]
    if missing:
        raise ParityError(f"the released Aggregator takes no {', '.join(missing)}; is this a VGGT release?")
    unmapped = set(our_config) - set(SHARED_ARGS) - set(RUNTIME_ARGS) - {"patch_embed_dims"}
    if unmapped:
        raise ParityError(f"no released counterpart known for our argument(s) {sorted(unmapped)}")
    kwargs = {name: our_config[name] for name in SHARED_ARGS}
    kwargs["aa_order"] = list(kwargs["aa_order"])
    return kwargs


# ------------------------------------------------------------------ weights
@torch.no_grad()
def randomise(module: nn.Module, seed: int) -> None:
    """Give every parameter a random value away from its init, at a scale that keeps
    activations O(1).

    The released init is nearly an identity: LayerScale 0.01, special tokens ~1e-6,
    zero biases. Under it a wrong token slot or a missing bias would change the output
    by far less than the fp32 rounding. Unknown parameter kinds raise, so a new
    parameter cannot be left at its init without notice.
    """
    gen = torch.Generator().manual_seed(seed)

    def randn(shape):
        return torch.randn(shape, generator=gen, dtype=torch.float64)

    for name, param in module.named_parameters():
        leaf = name.rsplit(".", 1)[-1]
        if leaf == "gamma":  # LayerScale
            value = 0.5 + 0.25 * randn(param.shape)
        elif leaf == "pos_embed":
            value = 0.5 * randn(param.shape)
        elif leaf in ("camera_token", "register_token", "cls_token", "register_tokens", "mask_token"):
            value = randn(param.shape)
        elif param.dim() == 1 and "norm" in name:  # LayerNorm, q_norm / k_norm included
            value = 1.0 + 0.3 * randn(param.shape) if leaf == "weight" else 0.2 * randn(param.shape)
        elif param.dim() >= 2:  # Linear / Conv weights
            value = randn(param.shape) / math.sqrt(math.prod(param.shape[1:]))
        elif leaf == "bias":
            value = 0.1 * randn(param.shape)
        else:
            raise ParityError(f"randomise: no rule for parameter {name} {tuple(param.shape)}")
        param.copy_(value.to(param.dtype))


def transfer_weights(ours: nn.Module, released: nn.Module) -> int:
    """Load our state dict into the released module strictly; returns the tensor count.

    A key or shape mismatch raises ONE ParityError listing all of them. torch would
    stop at the first shape error, and a bare strict-load error reads as a bug of the
    tool rather than a difference of the two models.
    """
    ours_sd = ours.state_dict()
    problems = state_dict_mismatches(
        released.state_dict(),
        ours_sd,
        source_name="ours",
        target_name="released",
        missing="only in released",
        unexpected="only in ours",
    )
    if problems:
        raise ParityError("state dicts do not match:\n" + "\n".join(problems))
    released.load_state_dict(ours_sd, strict=True)
    return len(ours_sd)


# ------------------------------------------------------------------ comparison
def _diff(layer: int, ours: torch.Tensor, released: torch.Tensor) -> LayerDiff:
    """Relative and max-abs error, computed in float64 so the measure adds no rounding."""
    a, b = ours.double(), released.double()
    err = a - b
    ref_norm = b.norm().item()
    rel = err.norm().item() / ref_norm if ref_norm > 0 else (0.0 if not err.any() else math.inf)
    return LayerDiff(layer, rel, err.abs().max().item())


@torch.no_grad()
def compare_layers(ours: Aggregator, released: nn.Module, images: torch.Tensor) -> list[LayerDiff]:
    """Run both on ``images`` and diff every layer; ours layer i+1 = released output_list[i].

    ``released`` has the released API: ``forward(images) -> (output_list, patch_start_idx)``.
    Different layer counts, special-token counts, shapes or dtypes raise ParityError,
    because then the numbers would not compare like with like.
    """
    ours_out = ours(images, layers="all")
    released_out, patch_start_idx = released(images)
    if patch_start_idx != ours.num_special_tokens:
        raise ParityError(f"patch_start_idx: released {patch_start_idx}, ours {ours.num_special_tokens}")
    if len(released_out) != len(ours_out):
        raise ParityError(f"layer count: released {len(released_out)}, ours {len(ours_out)}")
    diffs = []
    for layer, b in enumerate(released_out, start=1):
        a = ours_out[layer]
        if a.shape != b.shape or a.dtype != b.dtype:
            raise ParityError(f"layer {layer}: ours {tuple(a.shape)} {a.dtype}, released {tuple(b.shape)} {b.dtype}")
        diffs.append(_diff(layer, a, b))
    return diffs


def run_config(
    config: ParityConfig,
    released_cls: Callable[..., nn.Module],
    dtypes: Sequence[torch.dtype] = (torch.float32, torch.float64),
    progress: Callable[[str], None] = lambda line: None,
) -> ConfigResult:
    """Build both models with the same random weights and compare them in each dtype.

    The weights are drawn in fp32. Casting them to fp64 is exact, so both dtypes compare
    the same model.
    """
    our_config = config.our_config()
    kwargs = released_kwargs(our_config, released_cls)
    start = time.perf_counter()
    ours = build_aggregator(config.preset, **config.overrides).eval()
    released = released_cls(**kwargs).eval()
    randomise(ours, config.seed)
    n_tensors = transfer_weights(ours, released)
    num_params = sum(p.numel() for p in ours.parameters())
    progress(
        f"{config.name}: built, {n_tensors} tensors / {num_params:,} parameters transferred strictly "
        f"({time.perf_counter() - start:.1f}s)"
    )
    gen = torch.Generator().manual_seed(config.seed + 1)
    images = torch.rand(config.batch, config.frames, 3, config.height, config.width, generator=gen)
    diffs = {}
    for dtype in dtypes:
        start = time.perf_counter()
        ours.to(dtype)
        released.to(dtype)
        diffs[dtype] = compare_layers(ours, released, images.to(dtype))
        worst = max(d.rel_err for d in diffs[dtype])
        progress(
            f"{config.name}: {_dtype_name(dtype)} compared, max rel err {worst:.2e} "
            f"({time.perf_counter() - start:.1f}s)"
        )
    return ConfigResult(config, kwargs, num_params, diffs)


def failures(results: Sequence[ConfigResult], tolerances: dict) -> list[str]:
    """One line per (config, dtype, layer) whose relative error is not under the tolerance."""
    lines = []
    for result in results:
        for dtype, diffs in result.diffs.items():
            for d in diffs:
                if not d.within(tolerances[dtype]):
                    lines.append(
                        f"{result.config.name} {_dtype_name(dtype)} layer {d.layer}: "
                        f"rel err {d.rel_err:.2e} >= {tolerances[dtype]:.0e}"
                    )
    return lines


# ------------------------------------------------------------------ report
def _dtype_name(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


def _short(dtype: torch.dtype) -> str:
    return {torch.float32: "fp32", torch.float64: "fp64"}.get(dtype, _dtype_name(dtype))


def render_table(result: ConfigResult, tolerances: dict) -> str:
    """Markdown: what was compared, then one row per layer with rel/max-abs error per dtype."""
    c = result.config
    overrides = "".join(f", {k}={v!r}" for k, v in c.overrides.items())
    released = ", ".join(f"{k}={v!r}" for k, v in result.released_kwargs.items())
    dtypes = list(result.diffs)
    header = ["layer"] + [f"{kind} {_short(dt)}" for dt in dtypes for kind in ("rel err", "max abs")] + ["ok"]
    lines = [
        f"### {c.name}",
        "",
        f"ours: `build_aggregator({c.preset!r}{overrides})`, {result.num_params:,} parameters  ",
        f"released: `Aggregator({released})`  ",
        f"input: B={c.batch}, S={c.frames}, {c.height}x{c.width} px, seed {c.seed}",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for i in range(len(result.diffs[dtypes[0]])):
        row = [str(result.diffs[dtypes[0]][i].layer)]
        ok = True
        for dt in dtypes:
            d = result.diffs[dt][i]
            row += [f"{d.rel_err:.2e}", f"{d.max_abs:.2e}"]
            ok = ok and d.within(tolerances[dt])
        lines.append("| " + " | ".join(row + ["yes" if ok else "**NO**"]) + " |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ CLI
def _config_list(text: str) -> list[ParityConfig]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in CONFIGS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown configuration(s) {unknown}; choose from {', '.join(CONFIGS)}")
    return [CONFIGS[name] for name in names]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m covis_lightning.backbone.parity",
        description="Compare our aggregator with the released VGGT Aggregator layer by layer, "
        "with the same random weights.",
    )
    parser.add_argument(
        "--vggt-src",
        default=None,
        help="directory containing the 'vggt' package (a facebookresearch/vggt clone or "
        "site-packages); default: import vggt from the environment",
    )
    parser.add_argument(
        "--configs",
        type=_config_list,
        default=list(CONFIGS.values()),
        help=f"comma-separated, from: {', '.join(CONFIGS)} (default: all)",
    )
    parser.add_argument("--dtype", nargs="+", choices=list(DTYPES), default=list(DTYPES))
    parser.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCES[torch.float32],
        help="max relative error per layer in float32 (default %(default)g)",
    )
    parser.add_argument(
        "--tolerance-fp64",
        type=float,
        default=DEFAULT_TOLERANCES[torch.float64],
        help="max relative error per layer in float64 (default %(default)g)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry: 0 all layers under tolerance, 1 some are not, 2 the check could not run."""
    args = _parser().parse_args(argv)
    dtypes = [DTYPES[name] for name in dict.fromkeys(args.dtype)]
    tolerances = {torch.float32: args.tolerance, torch.float64: args.tolerance_fp64}

    def progress(line: str) -> None:
        print(f"[parity] {line}", file=sys.stderr, flush=True)

    try:
        released_cls = import_released_aggregator(args.vggt_src)
        progress(f"released Aggregator: {inspect.getsourcefile(released_cls)}")
        results = []
        for index, config in enumerate(args.configs, start=1):
            progress(f"({index}/{len(args.configs)}) {config.name}")
            results.append(run_config(config, released_cls, dtypes, progress))
            print(render_table(results[-1], tolerances), flush=True)
    except ParityError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failed = failures(results, tolerances)
    limits = ", ".join(f"{_short(dt)} < {tolerances[dt]:g}" for dt in dtypes)
    if failed:
        print(f"FAIL: {len(failed)} layer output(s) over tolerance ({limits}):")
        print("\n".join(f"  {line}" for line in failed))
        return 1
    worst = ", ".join(f"{_short(dt)} {max(d.rel_err for r in results for d in r.diffs[dt]):.2e}" for dt in dtypes)
    print(f"PASS: every layer of {len(results)} configuration(s) under tolerance ({limits}); max rel err {worst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
