"""DDP equivalence: 2 gloo CPU ranks with uneven shares (one rank may be empty) vs 1 process."""

import os
import socket

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from covis_lightning.metrics import DifficultyIoU, GraphIoU, build_eval_metrics


def data():
    gen = torch.Generator().manual_seed(11)
    n = 157
    labels = (torch.rand(n, generator=gen) < 0.45).float()
    labels[5] = float("nan")
    probs = (0.5 * labels.nan_to_num(0) + 0.5 * torch.rand(n, generator=gen)).clamp(0, 1)
    graph = torch.randint(0, 12, (n,), generator=gen)  # graphs split across ranks
    overlap = torch.rand(n, generator=gen) * 0.7
    overlap[::9] = float("nan")
    return probs, labels, graph, overlap


# scenario -> per-rank slices (uneven; "empty" leaves rank 1 without any update)
SCENARIOS = {"uneven": [slice(0, 120), slice(120, None)], "empty": [slice(0, None), slice(0, 0)]}


def make_metrics():
    return {
        "per_graph": GraphIoU(protocol="per_graph", thresholds=23),
        "pooled": GraphIoU(preset="research"),
        "difficulty": DifficultyIoU(thresholds=23, edge_protocol="per_graph"),
        "eval": build_eval_metrics("val", thresholds=23),
    }


def compute_all(metrics):
    out = {}
    for name in ("per_graph", "pooled"):
        out[f"{name}/compute"] = metrics[name].compute().double()
        for key, value in metrics[name].summary().items():
            out[f"{name}/{key}"] = value.double()
        out[f"{name}/curve"] = metrics[name].curve()[1]
    for key, value in metrics["difficulty"].compute().items():
        out[f"difficulty/{key}"] = value.double()
    for key, value in metrics["difficulty"].curves().items():
        out[f"difficulty/{key}_curve"] = value.double()
    for key, value in metrics["eval"].compute().items():
        out[f"eval/{key}"] = value.double()
    for key, value in metrics["eval"].calibration.reliability().items():
        out[f"eval/reliability_{key}"] = value.double()
    return out


def update_all(metrics, probs, labels, graph, overlap, batch=17):
    for start in range(0, len(probs), batch):
        part = slice(start, start + batch)
        metrics["per_graph"].update(probs[part], labels[part], graph[part])
        metrics["pooled"].update(probs[part], labels[part], graph[part])
        metrics["difficulty"].update(probs[part], labels[part], graph[part], overlap[part])
        metrics["eval"].update(probs[part], labels[part], graph[part], overlap[part])


def worker(rank, world, port, folder):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        probs, labels, graph, overlap = data()
        results = {}
        for scenario, slices in SCENARIOS.items():
            metrics = make_metrics()
            part = slices[rank]
            update_all(metrics, probs[part], labels[part], graph[part], overlap[part])
            results[scenario] = compute_all(metrics)
        results["forward"] = forward_of_rank(rank)
        torch.save(results, os.path.join(folder, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def forward_of_rank(rank):
    """The batch values forward() returns on one rank: that rank's batch alone, never synced (both
    ranks call it, so a synced batch metric would return the union of the two batches)."""
    probs, labels, graph, overlap = data()
    part = SCENARIOS["uneven"][rank]
    batch = slice(part.start, part.start + 40)
    out = build_eval_metrics("val", thresholds=23)(probs[batch], labels[batch], graph[batch], overlap[batch])
    return {key: value.double() for key, value in out.items()}


def free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_two_ranks_equal_one(tmp_path):
    mp.spawn(worker, args=(2, free_port(), str(tmp_path)), nprocs=2, join=True)
    single = make_metrics()
    update_all(single, *data())
    expected = compute_all(single)
    assert int(expected["per_graph/num_graphs"]) == 12
    for rank in range(2):
        results = torch.load(tmp_path / f"rank{rank}.pt")
        forward, alone = results.pop("forward"), forward_of_rank(rank)
        assert set(forward) == set(alone) and len(alone) > 10
        for key, value in alone.items():
            assert torch.allclose(forward[key], value, atol=1e-6, equal_nan=True), ("forward", rank, key)
        for scenario, got in results.items():
            assert set(got) == set(expected), scenario
            for key, value in expected.items():
                # exact for the histogram states; torchmetrics' float reductions allow ~1e-6
                assert torch.allclose(got[key], value, atol=1e-6, equal_nan=True), (scenario, rank, key)
