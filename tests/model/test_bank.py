"""HeadBank / Head / resolve_bank on the tiny backbone (no Trainer): independence, sharing, errors."""

from __future__ import annotations

import inspect
import weakref
from types import SimpleNamespace

import pytest
import torch

from covis_lightning.backbone import build_aggregator
from covis_lightning.model.bank import SINGLE_HEAD, HeadBank, resolve_bank
from covis_lightning.model.head import HEAD_FIELDS, HeadSpec, head_seed
from covis_lightning.model.module import CoVisModel

IMAGES = torch.rand(2, 3, 3, 56, 56, generator=torch.Generator().manual_seed(0))
PAIRS = torch.tensor([[0, 0, 1], [0, 1, 2], [1, 0, 2], [1, 1, 2]])
LABEL = torch.tensor([1.0, 0.0, 1.0, 0.0])
SMALL = {"layers": "all", "proj_dim": 16, "num_queries": 2, "summary_heads": 2}


@pytest.fixture(scope="module")
def backbone():
    torch.manual_seed(0)
    return build_aggregator("tiny").freeze()


def make_bank(backbone, entries: dict, seed: int = 2026) -> HeadBank:
    specs = resolve_bank(entries, SMALL)
    return HeadBank(specs, backbone.depth, backbone.out_dim, backbone.num_special_tokens, run_seed=seed)


def train(bank: HeadBank, backbone, steps: int = 3) -> None:
    optimizer = torch.optim.AdamW(bank.parameters(), lr=1e-2, weight_decay=1e-4)
    bank.train()
    for _ in range(steps):
        outs = bank(backbone, IMAGES, PAIRS)
        loss = sum(bank[name].losses(out, LABEL, LABEL * 0.7)["loss"] for name, out in outs.items())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


def head_state(bank: HeadBank, name: str) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in bank[name].state_dict().items()}


def test_head_trained_beside_three_others_equals_head_trained_alone(backbone):
    target = {"layers": "2-4", "regression_weight": 0.5}
    alone = make_bank(backbone, {"t": target})
    crowd = make_bank(
        backbone,
        {
            "x": {"layers": "1-4", "head": "standard"},
            "t": target,
            "y": {"layers": "4", "head": "single", "pair_features": "simple"},
            "z": {"layers": "1-2", "drop_special_tokens": True},
        },
    )
    before = head_state(alone, "t")
    for key, value in head_state(crowd, "t").items():
        torch.testing.assert_close(value, before[key], rtol=0, atol=0, msg=f"init differs: {key}")
    torch.manual_seed(123)  # the global stream must not matter either
    train(alone, backbone)
    torch.manual_seed(456)
    train(crowd, backbone)
    after = head_state(alone, "t")
    moved = any(not torch.equal(after[k], before[k]) for k in after)
    assert moved, "training did not change the head"
    for key, value in head_state(crowd, "t").items():
        torch.testing.assert_close(value, after[key], rtol=1e-6, atol=1e-7, msg=key)
    # ... and the scores too
    alone.eval(), crowd.eval()
    with torch.no_grad():
        a = alone(backbone, IMAGES, PAIRS)["t"]
        b = crowd(backbone, IMAGES, PAIRS)["t"]
    torch.testing.assert_close(a.logit, b.logit, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(a.strength, b.strength, rtol=1e-6, atol=1e-6)


def test_dropout_masks_come_from_the_heads_own_stream(backbone):
    bank = make_bank(backbone, {"t": {"layers": "3-4"}}).train()
    torch.manual_seed(1)
    first = bank(backbone, IMAGES, PAIRS)["t"].logit
    again = make_bank(backbone, {"t": {"layers": "3-4"}}).train()
    torch.manual_seed(2)
    second = again(backbone, IMAGES, PAIRS)["t"].logit
    torch.testing.assert_close(first, second, rtol=0, atol=0)
    third = bank(backbone, IMAGES, PAIRS)["t"].logit  # the stream advances: a new mask
    assert not torch.equal(first, third)


def test_heads_of_another_name_or_run_seed_start_elsewhere(backbone):
    a = make_bank(backbone, {"a": {}, "b": {}})
    wa, wb = (a[n].embedder.projector[0].weight for n in ("a", "b"))
    assert not torch.equal(wa, wb)
    other_seed = make_bank(backbone, {"a": {}}, seed=7)
    assert not torch.equal(other_seed["a"].embedder.projector[0].weight, wa)
    assert head_seed(2026, "a") == head_seed(2026, "a") != head_seed(2027, "a")


def test_bank_scores_equal_each_head_run_alone_with_mixed_special_tokens(backbone):
    entries = {
        "keep": {"layers": "1-3"},
        "drop": {"layers": "2-4", "drop_special_tokens": True},
        "zs": {"layers": "3-4", "head": "zero_shot", "zero_shot_pooling": "mean_max"},
    }
    bank = make_bank(backbone, entries).eval()
    assert bank.layers == [1, 2, 3, 4] and not bank.drop_in_backbone
    with torch.no_grad():
        together = bank(backbone, IMAGES, PAIRS)
        for name, entry in entries.items():
            alone = make_bank(backbone, {name: entry}).eval()(backbone, IMAGES, PAIRS)[name]
            torch.testing.assert_close(together[name].logit, alone.logit, rtol=1e-5, atol=1e-6, msg=name)
            torch.testing.assert_close(together[name].alpha, alone.alpha, msg=name)
    assert together["zs"].zero_shot and together["zs"].layer_scores.shape == (2, 4)


class CountingBackbone(torch.nn.Module):
    """Yields fake layer tokens and records how many earlier layers' tokens are still alive."""

    depth, out_dim, num_special_tokens = 6, 8, 5

    def __init__(self):
        super().__init__()
        self.alive_at_yield: list[int] = []
        self.requested = None
        self.refs: list[weakref.ref] = []

    def iter_layers(self, images, layers, drop_special_tokens=False, patch_tokens=None):
        self.requested = list(layers)
        for layer in layers:
            self.alive_at_yield.append(sum(r() is not None for r in self.refs))
            tokens = torch.randn(images.shape[0], images.shape[1], 7, self.out_dim)
            self.refs.append(weakref.ref(tokens))
            yield layer, tokens
            del tokens


def test_layers_are_consumed_one_at_a_time_up_to_the_deepest_needed():
    fake = CountingBackbone()
    specs = resolve_bank(
        {"a": {"layers": "2-3"}, "b": {"layers": "3"}, "c": {"layers": "1", "head": "zero_shot"}}, SMALL
    )
    bank = HeadBank(specs, fake.depth, fake.out_dim, fake.num_special_tokens, run_seed=0)
    with torch.no_grad():
        outs = bank(fake, torch.zeros(2, 3, 3, 4, 4), PAIRS)
    assert fake.requested == [1, 2, 3]  # early exit: layers 4-6 are never asked for
    assert bank.layers == [1, 2, 3]  # the layers the forward asks the backbone for, deepest last
    assert fake.alive_at_yield == [0, 0, 0], "an earlier layer's tokens were still held"
    assert set(outs) == {"a", "b", "c"}


def test_single_head_config_is_a_bank_of_one_with_the_model_keys():
    specs = resolve_bank(None, {"layers": "14-24", "head": "standard", "lr": 1.0})
    assert list(specs) == [SINGLE_HEAD]
    assert specs[SINGLE_HEAD] == HeadSpec(layers="14-24", head="standard")
    specs = resolve_bank({"r": {"regression_weight": 2.0}}, {"layers": "19-24", "pair_features": "simple"})
    assert specs["r"] == HeadSpec(layers="19-24", pair_features="simple", regression_weight=2.0)
    listed = resolve_bank([{"name": "r", "layers": "24", "head": "single"}], {})
    assert listed["r"].layers == "24"


TINY_HEAD = {"proj_dim": 16, "num_queries": 2, "summary_heads": 2}


def test_the_single_head_model_keys_take_their_defaults_from_head_spec():
    """HeadSpec is the one default of every head setting: the model's flat keys (``--model.layers``)
    are exactly its fields, with its defaults, so a model built without them is HeadSpec()."""
    parameters = inspect.signature(CoVisModel.__init__).parameters
    assert {k: parameters[k].default for k in HEAD_FIELDS} == HeadSpec().as_hparams()
    model = CoVisModel(backbone="tiny-24", num_queries=2, proj_dim=32, summary_heads=2)
    assert model.bank[SINGLE_HEAD].spec == HeadSpec(num_queries=2, proj_dim=32, summary_heads=2)


def test_top_layer_means_something_only_for_a_gate_or_one_layer():
    """Head.uniform_top (predict writes top_layer -1): an ungated mixture of several layers."""
    specs = resolve_bank(
        {
            "moe": {"layers": "2-4"},
            "std": {"layers": "2-4", "head": "standard"},
            "one": {"layers": "3", "head": "single"},
        },
        SMALL,
    )
    bank = HeadBank(specs, depth=4, token_dim=8, num_special_tokens=1, run_seed=0)
    assert {name: bank[name].uniform_top for name in bank.names()} == {"moe": False, "std": True, "one": False}


def test_only_a_bank_has_a_recorder():
    assert CoVisModel(backbone="tiny", layers="all", **TINY_HEAD).recorder is None
    banked = CoVisModel(backbone="tiny", layers="all", bank={"a": {}, "b": {"layers": "2-4"}}, **TINY_HEAD)
    assert banked.recorder is not None and banked.recorder.bank is banked.bank


@pytest.mark.parametrize(
    "bank,message",
    [
        ({}, "model.bank is empty"),
        ([], "model.bank is empty"),
        ([{"name": "a"}, {"name": "a", "layers": "2"}], "model.bank.a: head name 'a' appears twice"),
        ({"l24": {}, "L24": {}}, "model.bank.L24: head name 'L24' appears twice"),
        ({"a": {"layer": "1-3"}}, r"model.bank.a: unknown key\(s\) \['layer'\]"),
        ({"a.b": {}}, "model.bank key 'a.b': a head name must be"),
        ({"a\n": {}}, r"model.bank key 'a\\n': a head name must be letters"),  # "$" also matches before "\n"
        ({1: {}}, "model.bank key 1: a head name must be a string, got the int 1 .*quote it: '1'"),
        ({True: {}}, "model.bank key True: a head name must be a string, got the bool"),
        ([{"name": 7}], r"model.bank\[0\].name: a head name must be a string, got the int 7"),
        ({"ok": {}, "checkpoints": {}}, "model.bank.checkpoints: 'checkpoints' names a run folder"),
        ({"Val": {}}, "model.bank.Val: 'Val' names a run folder"),  # the same folder on a case-insensitive disk
        ({"a": "1-24"}, "model.bank.a must be a mapping"),
        ([{"layers": "1"}], r"model.bank\[0\]: a list entry must be a mapping with a 'name'"),
    ],
)
def test_bad_bank_configs_name_the_head(bank, message):
    with pytest.raises(ValueError, match=message):
        resolve_bank(bank, {})


def test_yaml_number_keys_are_refused_and_quoted_names_stay_apart():
    """Unquoted 1 and 01 load as the same YAML integer (one head would vanish): refused, naming it;
    quoted, they are two heads whose names are the strings as written."""
    import yaml

    merged = yaml.safe_load("1: {layers: '1'}\n01: {layers: '2'}\n")
    assert merged == {1: {"layers": "2"}}  # what the YAML reader hands over: already one head
    with pytest.raises(ValueError, match="model.bank key 1: a head name must be a string"):
        resolve_bank(merged, {})
    quoted = resolve_bank(yaml.safe_load("'1': {layers: '1'}\n'01': {layers: '2'}\n"), {})
    assert list(quoted) == ["1", "01"] and [spec.layers for spec in quoted.values()] == ["1", "2"]


@pytest.mark.parametrize(
    "entry,message",
    [
        ({"layers": "1-25"}, r"model.bank.deep.layers: .*25"),
        ({"layers": "2-4", "head": "single"}, "model.bank.deep.head='single' needs exactly one layer"),
        ({"head": "mlp"}, "model.bank.deep.head must be one of"),
        ({"head": "zero_shot", "regression_weight": 1.0}, "model.bank.deep.head='zero_shot' has no parameters"),
        ({"regression_weight": -1.0}, "model.bank.deep.regression_weight must be a finite number >= 0"),
        ({"pair_features": "diff"}, "pair_features must be one of"),
    ],
)
def test_bad_head_settings_name_the_head(backbone, entry, message):
    with pytest.raises(ValueError, match=message):
        make_bank(backbone, {"ok": {"layers": "1-2"}, "deep": {**entry, "layers": entry.get("layers", "1-4")}})


def test_bank_export_swaps_all_heads_and_keeps_an_unimproved_heads_best(tmp_path):
    """Each validation exports every head's last.ckpt and the improved heads' best.ckpt as ONE set;
    a head that did not improve keeps its earlier best.ckpt in the new set."""
    from covis_lightning.model.bank_outputs import BankRecorder

    heads = {name: SimpleNamespace(zero_shot=name == "z") for name in ("a", "b", "z")}
    trainer = SimpleNamespace(
        fast_dev_run=False,
        sanity_checking=False,
        is_global_zero=True,
        checkpoint_callback=SimpleNamespace(dirpath=str(tmp_path / "checkpoints")),
    )
    model = SimpleNamespace(trainer=trainer, step=0)
    model.export_head_checkpoint = lambda name: {"head": name, "global_step": model.step}

    class Bank:  # what the recorder reads of a HeadBank: the names and each head's zero_shot
        def names(self):
            return list(heads)

        def __getitem__(self, name):
            return heads[name]

    recorder = BankRecorder(Bank())  # type: ignore[arg-type]
    model.step = 1
    recorder._export(trainer, ["a", "b"], model.export_head_checkpoint)
    model.step = 2
    recorder._export(trainer, ["b"], model.export_head_checkpoint)
    folder = tmp_path / "checkpoints" / "heads"
    saved = {
        p.relative_to(folder).as_posix(): torch.load(p, weights_only=True, map_location="cpu")["global_step"]
        for p in folder.rglob("*.ckpt")
    }
    assert saved == {"a/last.ckpt": 2, "a/best.ckpt": 1, "b/last.ckpt": 2, "b/best.ckpt": 2}  # z: zero-shot
    assert sorted(p.name for p in folder.parent.iterdir()) == ["heads"]
