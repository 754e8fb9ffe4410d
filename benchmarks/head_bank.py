"""Head bank vs separate runs: training-step time and peak memory, as ratios from one run.

    python benchmarks/head_bank.py                          # vggt-1b at 224 px and tiny-24 at 28 px
    python benchmarks/head_bank.py --presets tiny-24 --rounds 5

One pairwise training step = frozen backbone forward (no grad, early exit at the deepest layer
needed) + every head's embedder, pair features, head, BCE, backward and one AdamW step. Three
settings over the paper's six layer-range heads (1-24, 14-24, 19-24, 21-24, 24, 1-12; MoE,
full features, the paper's head sizes):

  (a) the single 1-24 head,
  (b) the six heads trained separately: one step of each, summed (each pays its own backbone pass),
  (c) the six heads in one HeadBank (one backbone pass per step).

Targets: (c) <= 1.5 x (a) and (c) <= 0.3 x (b). Backbone weights are random (speed does not
depend on their values); nothing is downloaded. The machine may be shared, so the settings are
measured in interleaved rounds (a, b, c, a, b, c, ...) and the median per setting is reported.
Peak memory: a steady-state step (the second) of (a) and (c), each in a fresh subprocess: peak RSS
during the step minus the RSS before it (weights and AdamW state excluded; backbone tokens, head
activations and gradients included).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import torch
import torch.nn.functional as F

from covis_lightning.backbone import build_aggregator
from covis_lightning.model.bank import HeadBank, resolve_bank

SIZES = {"vggt-1b": 224, "tiny-24": 28, "tiny": 56}
PAPER_RANGES = ("1-24", "14-24", "19-24", "21-24", "24", "1-12")


def head_entries(ranges: tuple[str, ...]) -> dict[str, dict]:
    return {f"l{r.replace('-', '_')}": {"layers": r} for r in ranges}  # MoE as the paper's rows (24: one layer)


class Setting:
    """A bank (one head or six) with its own optimizer, stepped on fixed random pairs."""

    def __init__(self, backbone, entries: dict[str, dict], n_pairs: int, size: int) -> None:
        specs = resolve_bank(entries, {})
        self.backbone = backbone
        self.bank = HeadBank(specs, backbone.depth, backbone.out_dim, backbone.num_special_tokens, run_seed=0)
        self.bank.train()
        self.optimizer = torch.optim.AdamW(self.bank.parameters(), lr=1e-4)
        generator = torch.Generator().manual_seed(0)
        self.images = torch.rand(n_pairs, 2, 3, size, size, generator=generator)
        self.pairs = torch.stack(
            [torch.arange(n_pairs), torch.zeros(n_pairs, dtype=torch.long), torch.ones(n_pairs, dtype=torch.long)], 1
        )
        self.labels = (torch.rand(n_pairs, generator=generator) > 0.5).float()

    def step(self) -> float:
        start = time.perf_counter()
        outs = self.bank(self.backbone, self.images, self.pairs)
        loss = sum(F.binary_cross_entropy_with_logits(o.logit, self.labels) for o in outs.values())
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return time.perf_counter() - start


def settings(backbone, n_pairs: int, size: int) -> dict[str, list[Setting]]:
    six = head_entries(PAPER_RANGES)
    return {
        "a": [Setting(backbone, head_entries(("1-24",)), n_pairs, size)],
        "b": [Setting(backbone, {name: entry}, n_pairs, size) for name, entry in six.items()],
        "c": [Setting(backbone, six, n_pairs, size)],
    }


def build_backbone(preset: str):
    torch.manual_seed(0)
    return build_aggregator(preset).freeze()


def time_preset(preset: str, n_pairs: int, rounds: int) -> dict[str, float]:
    size = SIZES[preset]
    backbone = build_backbone(preset)
    runs = settings(backbone, n_pairs, size)
    for group in runs.values():  # warm-up: allocations, kernel choice, AdamW state
        for s in group:
            s.step()
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(rounds):  # interleaved: a shared machine's load hits every setting alike
        for key, group in runs.items():
            times[key].append(sum(s.step() for s in group))
    return {key: statistics.median(v) for key, v in times.items()}


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def peak_memory_child(preset: str, key: str, n_pairs: int) -> None:
    """Subprocess body: a steady-state step of setting ``key`` (a: one head, c: the six-head bank)."""
    backbone = build_backbone(preset)
    entries = head_entries(("1-24",)) if key == "a" else head_entries(PAPER_RANGES)
    setting = Setting(backbone, entries, n_pairs, SIZES[preset])
    setting.step()  # the first step allocates AdamW's state; measure a steady-state step
    with open("/proc/self/clear_refs", "w") as f:  # reset the peak (VmHWM) to the current RSS
        f.write("5")
    before = _status_kib("VmRSS")
    setting.step()
    print(json.dumps({"peak_step_bytes": max(_status_kib("VmHWM") - before, 0) * 1024}))


def peak_memory(preset: str, key: str, n_pairs: int, threads: int) -> float:
    cmd = [sys.executable, __file__, "--memory-child", preset, key, "--pairs", str(n_pairs), "--threads", str(threads)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
    return json.loads(out)["peak_step_bytes"] / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["tiny-24", "vggt-1b"])
    parser.add_argument("--pairs", type=int, default=2, help="pairs per step (2: the issue's setting)")
    parser.add_argument("--rounds", type=int, default=None, help="timed rounds (default: 7 tiny-24, 2 vggt-1b)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: the machine is shared)")
    parser.add_argument("--memory-child", nargs=2, metavar=("PRESET", "SETTING"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.memory_child:
        peak_memory_child(*args.memory_child, n_pairs=args.pairs)
        return
    print(
        "| preset | px | pairs | (a) 1-24 head s | (b) six separate s | (c) six in a bank s "
        "| (c)/(a) | (c)/(b) | peak MiB one head | peak MiB 6-head bank | ratio |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for preset in args.presets:
        rounds = args.rounds or (2 if preset == "vggt-1b" else 7)
        t = time_preset(preset, args.pairs, rounds)
        mem_a = peak_memory(preset, "a", args.pairs, args.threads)
        mem_c = peak_memory(preset, "c", args.pairs, args.threads)
        print(
            f"| {preset} | {SIZES[preset]} | {args.pairs} | {t['a']:.3f} | {t['b']:.3f} | {t['c']:.3f} "
            f"| {t['c'] / t['a']:.2f} | {t['c'] / t['b']:.2f} | {mem_a:.0f} | {mem_c:.0f} "
            f"| {mem_c / max(mem_a, 1e-9):.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
