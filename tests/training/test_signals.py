"""training.signals: SaveOnSignal's hooks driven directly with a stand-in trainer (SimpleNamespace:
a save_checkpoint that writes the step, a strategy that records its reduce and barrier calls). A
real signal is raised only at SaveOnSignal's own handler, and every handler is put back after each
test. The end-to-end kills (a SIGTERM mid-epoch, during validation) are in tests/reliability/."""

from __future__ import annotations

import logging
import signal
import threading
from types import SimpleNamespace

import pytest
import torch
from lightning.pytorch.utilities.exceptions import SIGTERMException

from covis_lightning.training import SaveOnSignal, signals
from covis_lightning.training.checkpointing import CovisCheckpoint
from covis_lightning.training.signals import exit_code

MODULE = SimpleNamespace(device=torch.device("cpu"))


@pytest.fixture(autouse=True)
def handlers():
    """SIGUSR1 / SIGUSR2 with a recognisable previous handler; the original ones put back after."""
    originals = {s: signal.getsignal(s) for s in (signal.SIGUSR1, signal.SIGUSR2)}
    previous = {}
    for s in originals:
        previous[s] = lambda signum, frame: None
        signal.signal(s, previous[s])
    yield previous
    for s, handler in originals.items():
        signal.signal(s, handler)


def stand_in(tmp_path, *, callback="default", sigterm=False, world_size=1, reduced=None, environment=None, step=7):
    calls = []

    def save_checkpoint(path, weights_only=False):
        calls.append(("save", weights_only))
        with open(path, "w") as handle:
            handle.write(f"step {trainer.global_step}")

    def reduce(tensor, reduce_op):
        value = None if tensor.device.type == "meta" else tensor.item()
        calls.append(("reduce", value, tensor.device, reduce_op))
        return torch.tensor(reduced) if reduced is not None else tensor

    def barrier(name):
        calls.append(("barrier", name))

    trainer = SimpleNamespace(
        checkpoint_callback=SimpleNamespace(dirpath=str(tmp_path / "ck")) if callback == "default" else callback,
        default_root_dir=str(tmp_path / "root"),
        global_step=step,
        received_sigterm=sigterm,
        world_size=world_size,
        is_global_zero=True,
        save_checkpoint=save_checkpoint,
        strategy=SimpleNamespace(reduce=reduce, barrier=barrier),
        _accelerator_connector=SimpleNamespace(
            cluster_environment=environment if environment is not None else SimpleNamespace()
        ),
        calls=calls,
    )
    return trainer


def messages(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == signals.__name__]


# ----------------------------------------------------------------------------- exit_code


@pytest.mark.parametrize(
    ("name", "code"),
    [("SIGTERM", 143), ("SIGUSR1", 138), ("SIGINT", 130), ("SIGUSR2", 140), ("a signal (on another rank)", 143)],
)
def test_exit_code_is_128_plus_the_signal_number(name, code):
    assert exit_code(name) == code


# ----------------------------------------------------------------------------- handlers


def test_defaults():
    callback = SaveOnSignal()
    assert callback.signals == () and callback.filename == "last.ckpt"
    assert callback.received is None and callback._saved is False and callback._previous == {}


def test_extra_signals_get_this_callbacks_handler_until_the_end(tmp_path, handlers):
    callback = SaveOnSignal(signals=["SIGUSR1", "SIGUSR2"])
    assert callback.signals == ("SIGUSR1", "SIGUSR2")
    trainer = stand_in(tmp_path)
    callback.on_train_start(trainer, MODULE)
    assert signal.getsignal(signal.SIGUSR1) == callback._handler
    assert signal.getsignal(signal.SIGUSR2) == callback._handler
    assert callback._previous == {signal.SIGUSR1: handlers[signal.SIGUSR1], signal.SIGUSR2: handlers[signal.SIGUSR2]}
    signal.raise_signal(signal.SIGUSR2)
    assert callback.received == "SIGUSR2"
    callback.on_train_end(trainer, MODULE)
    assert signal.getsignal(signal.SIGUSR1) is handlers[signal.SIGUSR1]
    assert signal.getsignal(signal.SIGUSR2) is handlers[signal.SIGUSR2]
    assert callback._previous == {}
    assert not (tmp_path / "ck").exists()  # a signal alone saves nothing: the next step does


def test_the_handler_records_the_signal_name():
    callback = SaveOnSignal()
    callback._handler(signal.SIGUSR1, None)
    assert callback.received == "SIGUSR1"
    callback._handler(int(signal.SIGTERM), None)
    assert callback.received == "SIGTERM"


def test_slurms_requeue_signal_stays_lightnings(tmp_path, handlers):
    environment = SimpleNamespace(auto_requeue=True, requeue_signal=signal.SIGUSR1)
    callback = SaveOnSignal(signals=("SIGUSR1", "SIGUSR2"))
    callback.on_train_start(stand_in(tmp_path, environment=environment), MODULE)
    assert signal.getsignal(signal.SIGUSR1) is handlers[signal.SIGUSR1]
    assert signal.getsignal(signal.SIGUSR2) == callback._handler
    assert callback._previous == {signal.SIGUSR2: handlers[signal.SIGUSR2]}


@pytest.mark.parametrize(
    "environment",
    [
        SimpleNamespace(auto_requeue=False, requeue_signal=signal.SIGUSR1),  # SLURM without requeue
        SimpleNamespace(auto_requeue=True, requeue_signal=signal.SIGUSR2),  # another requeue signal
        SimpleNamespace(auto_requeue=True),  # no requeue signal named
        SimpleNamespace(requeue_signal=signal.SIGUSR1),  # not SLURM
    ],
)
def test_the_signal_is_this_callbacks_unless_slurm_requeues_on_it(tmp_path, handlers, environment):
    callback = SaveOnSignal(signals=("SIGUSR1",))
    callback.on_train_start(stand_in(tmp_path, environment=environment), MODULE)
    assert signal.getsignal(signal.SIGUSR1) == callback._handler
    assert callback._previous == {signal.SIGUSR1: handlers[signal.SIGUSR1]}


def test_no_handler_from_another_thread(tmp_path, handlers):
    callback = SaveOnSignal(signals=("SIGUSR1",))
    errors = []

    def start():
        try:
            callback.on_train_start(stand_in(tmp_path), MODULE)
        except Exception as error:  # signal.signal refuses outside the main thread
            errors.append(error)

    thread = threading.Thread(target=start)
    thread.start()
    thread.join()
    assert errors == [] and callback._previous == {}
    assert signal.getsignal(signal.SIGUSR1) is handlers[signal.SIGUSR1]


# ----------------------------------------------------------------------------- checkpoint_path


def test_the_checkpoint_path_is_in_the_checkpoint_callbacks_folder(tmp_path):
    assert SaveOnSignal().checkpoint_path(stand_in(tmp_path)) == tmp_path / "ck" / "last.ckpt"
    assert SaveOnSignal(filename="stop.ckpt").checkpoint_path(stand_in(tmp_path)) == tmp_path / "ck" / "stop.ckpt"


@pytest.mark.parametrize("callback", [None, SimpleNamespace(dirpath=None)])
def test_without_a_checkpoint_folder_the_path_is_under_the_root_dir(tmp_path, callback):
    path = SaveOnSignal().checkpoint_path(stand_in(tmp_path, callback=callback))
    assert path == tmp_path / "root" / "checkpoints" / "last.ckpt"


# ----------------------------------------------------------------------------- on_train_batch_end


def test_no_signal_no_save(tmp_path, caplog):
    trainer = stand_in(tmp_path)
    callback = SaveOnSignal()
    with caplog.at_level(logging.WARNING):
        assert callback.on_train_batch_end(trainer, MODULE, None, None, 0) is None
    assert trainer.calls == [] and callback._saved is False
    assert not (tmp_path / "ck").exists() and messages(caplog) == []


def test_lightnings_sigterm_flag_saves_last_and_stops_with_143(tmp_path, caplog):
    trainer = stand_in(tmp_path, sigterm=True)
    callback = SaveOnSignal()
    with caplog.at_level(logging.WARNING), pytest.raises(SIGTERMException) as info:
        callback.on_train_batch_end(trainer, MODULE, None, None, 3)
    assert info.value.code == 143
    path = tmp_path / "ck" / "last.ckpt"
    assert path.read_text() == "step 7"
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.ckpt"]
    assert trainer.calls == [("save", False), ("barrier", "atomic_save_checkpoint")]
    assert callback._saved is True
    assert messages(caplog) == [f"received SIGTERM: saved {path} at step 7; resume with --ckpt_path last"]
    assert [r.levelno for r in caplog.records] == [logging.WARNING]


def test_an_extra_signal_saves_and_stops_with_its_own_code(tmp_path, caplog):
    trainer = stand_in(tmp_path, sigterm=True)  # both: this callback's own signal is named
    callback = SaveOnSignal(filename="stop.ckpt")
    callback.received = "SIGUSR1"
    with caplog.at_level(logging.WARNING), pytest.raises(SIGTERMException) as info:
        callback.on_train_batch_end(trainer, MODULE, None, None, 3)
    assert info.value.code == 138
    path = tmp_path / "ck" / "stop.ckpt"
    assert path.read_text() == "step 7"
    assert messages(caplog) == [f"received SIGUSR1: saved {path} at step 7; resume with --ckpt_path last"]


def test_one_process_does_not_reduce(tmp_path):
    trainer = stand_in(tmp_path, world_size=1)
    SaveOnSignal().on_train_batch_end(trainer, MODULE, None, None, 0)
    assert trainer.calls == []


def test_ranks_agree_by_max_and_a_quiet_rank_saves_too(tmp_path, caplog):
    trainer = stand_in(tmp_path, world_size=2, reduced=1.0)  # another rank got the signal
    callback = SaveOnSignal()
    with caplog.at_level(logging.WARNING), pytest.raises(SIGTERMException) as info:
        callback.on_train_batch_end(trainer, MODULE, None, None, 0)
    assert info.value.code == 143
    path = tmp_path / "ck" / "last.ckpt"
    assert trainer.calls == [
        ("reduce", 0.0, torch.device("cpu"), "max"),
        ("save", False),
        ("barrier", "atomic_save_checkpoint"),
    ]
    assert messages(caplog) == [
        f"received a signal (on another rank): saved {path} at step 7; resume with --ckpt_path last"
    ]


def test_a_signalled_rank_sends_one_to_the_reduce(tmp_path):
    trainer = stand_in(tmp_path, world_size=4, sigterm=True)
    with pytest.raises(SIGTERMException):
        SaveOnSignal().on_train_batch_end(trainer, MODULE, None, None, 0)
    assert trainer.calls[0] == ("reduce", 1.0, torch.device("cpu"), "max")


def test_the_flag_is_on_the_modules_device(tmp_path):
    """NCCL reduces tensors on the GPU only: the flag is made on the module's device (meta here)."""
    trainer = stand_in(tmp_path, world_size=2, reduced=0.0)
    SaveOnSignal().on_train_batch_end(trainer, SimpleNamespace(device=torch.device("meta")), None, None, 0)
    assert trainer.calls == [("reduce", None, torch.device("meta"), "max")]


def test_no_rank_signalled_no_save(tmp_path):
    trainer = stand_in(tmp_path, world_size=2, reduced=0.0)
    SaveOnSignal().on_train_batch_end(trainer, MODULE, None, None, 0)
    assert trainer.calls == [("reduce", 0.0, torch.device("cpu"), "max")]
    assert not (tmp_path / "ck").exists()


# ----------------------------------------------------------------------------- _save and CovisCheckpoint


def test_a_save_to_last_tells_covis_checkpoint_its_step(tmp_path):
    checkpoint = CovisCheckpoint(dirpath=str(tmp_path / "ck"))
    trainer = stand_in(tmp_path, callback=checkpoint, sigterm=True, step=12)
    with pytest.raises(SIGTERMException):
        SaveOnSignal().on_train_batch_end(trainer, MODULE, None, None, 0)
    assert checkpoint._last_saved_step == 12
    assert (tmp_path / "ck" / "last.ckpt").read_text() == "step 12"


def test_a_save_under_another_name_leaves_covis_checkpoint_to_write_last(tmp_path):
    checkpoint = CovisCheckpoint(dirpath=str(tmp_path / "ck"))
    trainer = stand_in(tmp_path, callback=checkpoint, sigterm=True, step=12)
    with pytest.raises(SIGTERMException):
        SaveOnSignal(filename="stop.ckpt").on_train_batch_end(trainer, MODULE, None, None, 0)
    assert checkpoint._last_saved_step is None
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == ["stop.ckpt"]


def test_another_checkpoint_callback_gets_no_step(tmp_path):
    trainer = stand_in(tmp_path, sigterm=True)
    with pytest.raises(SIGTERMException):
        SaveOnSignal().on_train_batch_end(trainer, MODULE, None, None, 0)
    assert vars(trainer.checkpoint_callback) == {"dirpath": str(tmp_path / "ck")}


# ----------------------------------------------------------------------------- on_exception


def test_lightnings_own_sigterm_exception_saves_and_gets_143(tmp_path, caplog, handlers):
    trainer = stand_in(tmp_path, step=5)
    callback = SaveOnSignal(signals=("SIGUSR1",))
    callback.on_train_start(trainer, MODULE)
    exception = SIGTERMException()
    with caplog.at_level(logging.WARNING):
        callback.on_exception(trainer, MODULE, exception)
    assert exception.code == 143
    path = tmp_path / "ck" / "last.ckpt"
    assert path.read_text() == "step 5" and callback._saved is True
    assert messages(caplog) == [f"received SIGTERM: saved {path} at step 5; resume with --ckpt_path last"]
    assert signal.getsignal(signal.SIGUSR1) is handlers[signal.SIGUSR1] and callback._previous == {}


def test_lightnings_exception_after_an_extra_signal_gets_its_code(tmp_path, caplog):
    trainer = stand_in(tmp_path)
    callback = SaveOnSignal()
    callback.received = "SIGUSR2"
    exception = SIGTERMException()
    with caplog.at_level(logging.WARNING):
        callback.on_exception(trainer, MODULE, exception)
    assert exception.code == 140
    path = tmp_path / "ck" / "last.ckpt"
    assert messages(caplog) == [f"received SIGUSR2: saved {path} at step 7; resume with --ckpt_path last"]


def test_an_exception_after_a_save_is_not_saved_again(tmp_path, caplog):
    trainer = stand_in(tmp_path)
    callback = SaveOnSignal()
    callback._saved = True
    exception = SIGTERMException()
    with caplog.at_level(logging.WARNING):
        callback.on_exception(trainer, MODULE, exception)
    assert exception.code == 143
    assert trainer.calls == [] and messages(caplog) == []


def test_the_exception_this_callback_raised_is_left_as_it_is(tmp_path, caplog):
    trainer = stand_in(tmp_path)
    callback = SaveOnSignal()
    exception = SIGTERMException(138)
    with caplog.at_level(logging.WARNING):
        callback.on_exception(trainer, MODULE, exception)
    assert exception.code == 138
    assert trainer.calls == [] and messages(caplog) == [] and callback._saved is False


def test_another_exception_saves_nothing_and_restores_the_handlers(tmp_path, caplog, handlers):
    trainer = stand_in(tmp_path)
    callback = SaveOnSignal(signals=("SIGUSR2",))
    callback.on_train_start(trainer, MODULE)
    callback.received = "SIGUSR2"
    exception = RuntimeError("boom")
    with caplog.at_level(logging.WARNING):
        callback.on_exception(trainer, MODULE, exception)
    assert trainer.calls == [] and messages(caplog) == [] and callback._saved is False
    assert signal.getsignal(signal.SIGUSR2) is handlers[signal.SIGUSR2] and callback._previous == {}
