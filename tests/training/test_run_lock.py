"""training.run_lock: the run-folder lock (who holds it, taking, releasing, a stale lock taken over)
and the removal of a killed save's leftovers, driven directly (tmp_path folders, a stand-in
``os.kill`` for other processes, SimpleNamespace trainers for the callback). The end-to-end cases
(a second fit refused, a killed fit's lock taken over) are in tests/reliability/test_bad_inputs.py."""

from __future__ import annotations

import json
import locale
import logging
import os
import re
import socket
from pathlib import Path
from types import SimpleNamespace

import pytest

from covis_lightning.errors import ConfigError
from covis_lightning.training import run_lock
from covis_lightning.training.run_lock import (
    LOCK_NAME,
    RunFolderLock,
    lock_holder,
    release_lock,
    remove_leftovers,
    take_lock,
)

HOST = socket.gethostname()
LIVE, FOREIGN, DEAD = 4_000_001, 4_000_002, 4_000_003  # beyond any pid_max: only the stand-in knows them


@pytest.fixture(autouse=True)
def no_signal_to_this_process(monkeypatch):
    """Tests probe their own pid with the real ``os.kill(pid, 0)``; a bug that sends a real signal
    there would end pytest itself (mutmut saw exit -1, SIGHUP). It fails the test instead."""
    real_kill = os.kill

    def guarded(pid, sig):
        if pid == os.getpid() and sig != 0:
            raise AssertionError(f"signal {sig} sent to the test process itself")
        return real_kill(pid, sig)

    monkeypatch.setattr(os, "kill", guarded)


@pytest.fixture
def kills(monkeypatch):
    """``os.kill`` as a stand-in: LIVE is a running process, FOREIGN one of another user, every
    other pid is gone; records each call."""
    calls = []

    def kill(pid, sig):
        calls.append((pid, sig))
        if pid == LIVE:
            return None
        if pid == FOREIGN:
            raise PermissionError(1, "Operation not permitted")
        raise ProcessLookupError(3, "No such process")

    monkeypatch.setattr(os, "kill", kill)
    return calls


@pytest.fixture
def ascii_locale():
    """An ASCII locale (LC_CTYPE=C): a file read in the locale's encoding fails on UTF-8 bytes."""
    old = locale.setlocale(locale.LC_CTYPE)
    locale.setlocale(locale.LC_CTYPE, "C")
    yield
    locale.setlocale(locale.LC_CTYPE, old)


def write_utf8_lock(folder: Path, **holder) -> Path:
    """A lock written by another tool, non-ASCII characters as UTF-8 bytes."""
    path = folder / LOCK_NAME
    path.write_bytes(json.dumps(holder, ensure_ascii=False).encode("utf-8"))
    return path


def write_lock(folder: Path, **holder) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    path.write_text(json.dumps(holder), encoding="utf-8")
    return path


def messages(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == run_lock.__name__]


# ----------------------------------------------------------------------------- _alive


def test_alive_probes_with_signal_zero(kills):
    assert run_lock._alive(LIVE) is True
    assert run_lock._alive(FOREIGN) is True  # someone else's process: alive
    assert run_lock._alive(DEAD) is False
    assert kills == [(LIVE, 0), (FOREIGN, 0), (DEAD, 0)]


def test_alive_with_the_real_kill():
    assert run_lock._alive(os.getpid()) is True
    assert run_lock._alive(int(Path("/proc/sys/kernel/pid_max").read_text()) + 1) is False


# ----------------------------------------------------------------------------- lock_holder


def test_the_holder_of_a_live_fit_on_this_host(tmp_path, kills):
    write_lock(tmp_path, pid=LIVE, host=HOST, started="2026-12-25 05:00:00")
    assert lock_holder(tmp_path) == {"pid": LIVE, "host": HOST, "started": "2026-12-25 05:00:00"}
    assert kills == [(LIVE, 0)]


def test_the_holder_of_another_users_fit(tmp_path, kills):
    write_lock(tmp_path, pid=FOREIGN, host=HOST)
    assert lock_holder(tmp_path) == {"pid": FOREIGN, "host": HOST}


def test_a_lock_of_another_host_is_held_even_with_a_pid_gone_here(tmp_path, kills):
    write_lock(tmp_path, pid=DEAD, host=HOST + "-other", started="s")
    assert lock_holder(tmp_path) == {"pid": DEAD, "host": HOST + "-other", "started": "s"}
    assert kills == []  # another host's pid is never probed here


def test_a_lock_of_another_host_with_this_process_pid_is_held(tmp_path, kills):
    write_lock(tmp_path, pid=os.getpid(), host="elsewhere")
    assert lock_holder(tmp_path) == {"pid": os.getpid(), "host": "elsewhere"}


def test_a_lock_of_a_dead_process_here_is_no_holder(tmp_path, kills):
    write_lock(tmp_path, pid=DEAD, host=HOST, started="s")
    assert lock_holder(tmp_path) is None
    assert kills == [(DEAD, 0)]


def test_this_process_own_earlier_lock_is_no_holder(tmp_path, kills):
    write_lock(tmp_path, pid=os.getpid(), host=HOST)
    assert lock_holder(tmp_path) is None
    assert kills == []  # its own pid is not probed


def test_a_pid_and_host_written_as_strings_are_read(tmp_path, kills):
    write_lock(tmp_path, pid=str(LIVE), host=HOST)
    assert lock_holder(tmp_path) == {"pid": str(LIVE), "host": HOST}
    assert kills == [(LIVE, 0)]


@pytest.mark.parametrize(
    "text",
    [
        None,  # no lock file: OSError
        "{not json",  # ValueError
        json.dumps({"host": HOST}),  # no pid: KeyError
        json.dumps({"pid": LIVE}),  # no host: KeyError
        json.dumps([LIVE, HOST]),  # a list: TypeError
        json.dumps({"pid": None, "host": HOST}),  # TypeError
        json.dumps({"pid": "abc", "host": HOST}),  # ValueError
    ],
)
def test_no_or_an_unreadable_lock_is_no_holder(tmp_path, kills, text):
    if text is not None:
        (tmp_path / LOCK_NAME).write_text(text, encoding="utf-8")
    assert lock_holder(tmp_path) is None
    assert kills == []


def test_a_lock_is_read_as_utf8_whatever_the_locale(tmp_path, kills, ascii_locale):
    write_utf8_lock(tmp_path, pid=LIVE, host="hôte-ä")
    assert lock_holder(tmp_path) == {"pid": LIVE, "host": "hôte-ä"}


def test_a_lock_folder_given_as_a_string(tmp_path, kills):
    write_lock(tmp_path, pid=LIVE, host=HOST)
    assert lock_holder(str(tmp_path)) == {"pid": LIVE, "host": HOST}


# ----------------------------------------------------------------------------- take_lock


def test_take_lock_writes_this_process_record(tmp_path, monkeypatch):
    formats = []
    monkeypatch.setattr(run_lock.time, "strftime", lambda fmt: formats.append(fmt) or "2026-12-25 05:06:07")
    folder = tmp_path / "runs" / "r" / "version_0"  # not there yet, nor its parents
    path = take_lock(folder)
    assert path == folder / LOCK_NAME
    assert json.loads(path.read_text(encoding="utf-8")) == {
        "pid": os.getpid(),
        "host": HOST,
        "started": "2026-12-25 05:06:07",
    }
    assert formats == ["%Y-%m-%d %H:%M:%S"]
    assert sorted(p.name for p in folder.iterdir()) == [LOCK_NAME]


def test_take_lock_in_an_existing_folder_with_the_real_clock(tmp_path):
    path = take_lock(str(tmp_path))
    assert path == tmp_path / LOCK_NAME
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d", json.loads(path.read_text())["started"])


def test_the_lock_file_mode_is_read_write_for_all_but_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = take_lock(tmp_path)
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o7777 == 0o644


def in_use_message(folder, holder: str, started: str, lock) -> str:
    """The refusal a held run folder gets, written out in full (the text users read)."""
    return (
        f"run folder {folder} is in use by another fit: {holder} (started {started}; lock file {lock}). "
        "Wait for it, or give this run its own folder (another logger version, W&B id or checkpoint.dirpath); "
        "if that process is gone, delete the lock file"
    )


def test_a_live_holder_refuses_the_lock_naming_it(tmp_path, kills, caplog):
    path = write_lock(tmp_path, pid=LIVE, host=HOST, started="2026-12-25 04:00:00")
    before = path.read_text()
    with pytest.raises(ConfigError) as info:
        take_lock(tmp_path)
    assert str(info.value) == in_use_message(tmp_path, f"pid {LIVE} on host {HOST}", "2026-12-25 04:00:00", path)
    assert info.value.__cause__ is None and info.value.__suppress_context__
    assert path.read_text() == before  # the other fit's lock untouched
    assert messages(caplog) == []


def test_a_holder_without_a_start_time_is_named_with_a_question_mark(tmp_path, kills):
    path = write_lock(tmp_path, pid=7, host="elsewhere")
    with pytest.raises(ConfigError) as info:
        take_lock(tmp_path)
    assert str(info.value) == in_use_message(tmp_path, "pid 7 on host elsewhere", "?", path)


def test_a_stale_lock_is_taken_over_with_one_warning(tmp_path, kills, caplog, monkeypatch):
    monkeypatch.setattr(run_lock.time, "strftime", lambda fmt: "now")
    path = write_lock(tmp_path, pid=DEAD, host=HOST, started="earlier")
    with caplog.at_level(logging.WARNING):
        assert take_lock(tmp_path) == path
    assert json.loads(path.read_text()) == {"pid": os.getpid(), "host": HOST, "started": "now"}
    assert messages(caplog) == [
        f"taking over the stale lock {path} (pid {DEAD} on host {HOST}): that fit is no longer running"
    ]
    assert [r.levelno for r in caplog.records] == [logging.WARNING]


def test_an_unreadable_lock_is_taken_over_as_unreadable(tmp_path, caplog):
    path = tmp_path / LOCK_NAME
    path.write_text("{half a record", encoding="utf-8")
    with caplog.at_level(logging.WARNING):
        take_lock(tmp_path)
    assert json.loads(path.read_text())["pid"] == os.getpid()
    assert messages(caplog) == [f"taking over the stale lock {path} (unreadable): that fit is no longer running"]


def test_a_stale_lock_that_vanishes_before_its_removal(tmp_path, kills, caplog, monkeypatch):
    """Another starting fit removed the stale lock first: this one creates it anew."""
    path = write_lock(tmp_path, pid=DEAD, host=HOST)

    def describe_and_vanish(p):
        p.unlink()
        return "gone"

    monkeypatch.setattr(run_lock, "_describe", describe_and_vanish)
    with caplog.at_level(logging.WARNING):
        assert take_lock(tmp_path) == path
    assert json.loads(path.read_text())["pid"] == os.getpid()
    assert messages(caplog) == [f"taking over the stale lock {path} (gone): that fit is no longer running"]


def test_a_lock_that_keeps_reappearing_gives_up_after_two_tries(tmp_path, kills, caplog, monkeypatch):
    """Each try finds a (stale) lock again: another fit took it at the same moment."""
    path = write_lock(tmp_path, pid=DEAD, host=HOST)
    real_unlink = Path.unlink

    def unlink_and_reappear(self, missing_ok=False):
        real_unlink(self, missing_ok=missing_ok)
        self.write_text(json.dumps({"pid": DEAD, "host": HOST}))

    monkeypatch.setattr(Path, "unlink", unlink_and_reappear)
    with caplog.at_level(logging.WARNING), pytest.raises(ConfigError) as info:
        take_lock(tmp_path)
    assert str(info.value) == (
        f"run folder {tmp_path}: cannot take the lock {path} (another fit started at the same moment?)"
    )
    assert (
        messages(caplog)
        == [f"taking over the stale lock {path} (pid {DEAD} on host {HOST}): that fit is no longer running"] * 2
    )


# ----------------------------------------------------------------------------- _describe


@pytest.mark.parametrize(
    ("text", "described"),
    [
        (json.dumps({"pid": 12, "host": "h"}), "pid 12 on host h"),
        (json.dumps({"host": "h"}), "pid None on host h"),
        (json.dumps({"pid": 12}), "pid 12 on host None"),
        ("{not json", "unreadable"),  # ValueError
        (json.dumps([12, "h"]), "unreadable"),  # AttributeError
        (None, "unreadable"),  # OSError
    ],
)
def test_describe(tmp_path, text, described):
    path = tmp_path / LOCK_NAME
    if text is not None:
        path.write_text(text, encoding="utf-8")
    assert run_lock._describe(path) == described


def test_describe_reads_utf8_whatever_the_locale(tmp_path, ascii_locale):
    path = write_utf8_lock(tmp_path, pid=12, host="hôte")
    assert run_lock._describe(path) == "pid 12 on host hôte"


# ----------------------------------------------------------------------------- release_lock


def test_release_removes_this_process_lock(tmp_path):
    path = take_lock(tmp_path)
    release_lock(path)
    assert not path.exists()


def test_release_keeps_another_process_lock(tmp_path):
    path = write_lock(tmp_path, pid=os.getpid() + 1, host=HOST)
    release_lock(path)
    assert json.loads(path.read_text()) == {"pid": os.getpid() + 1, "host": HOST}


def test_release_reads_a_pid_written_as_a_string(tmp_path):
    path = write_lock(tmp_path, pid=str(os.getpid()), host=HOST)
    release_lock(path)
    assert not path.exists()


def test_release_reads_utf8_whatever_the_locale(tmp_path, ascii_locale):
    path = write_utf8_lock(tmp_path, pid=os.getpid(), host="hôte")
    release_lock(path)
    assert not path.exists()


@pytest.mark.parametrize(
    "text",
    [None, "{not json", json.dumps({"host": HOST}), json.dumps([os.getpid()]), json.dumps({"pid": "me"})],
)
def test_release_of_a_missing_or_unreadable_lock_is_quiet(tmp_path, text):
    path = tmp_path / LOCK_NAME
    if text is not None:
        path.write_text(text, encoding="utf-8")
    release_lock(path)
    assert path.exists() == (text is not None)


# ----------------------------------------------------------------------------- remove_leftovers


def test_leftovers_in_the_folder_and_its_heads_are_removed_with_one_warning(tmp_path, caplog):
    folder = tmp_path / "checkpoints"
    (folder / "heads" / "b").mkdir(parents=True)
    (folder / "heads" / "a").mkdir()
    (folder / "last.ckpt").write_bytes(b"k" * 10)
    (folder / ".last.ckpt.partial").write_bytes(b"x" * 1_000_000)
    (folder / ".best.ckpt.k2j4.tmp").write_bytes(b"y" * 40_000)
    (folder / "heads" / "b" / ".last.ckpt.partial").write_bytes(b"z" * 10_000)
    (folder / "heads" / "a" / ".h.ckpt.q9.tmp").write_bytes(b"")
    (folder / "heads" / "a" / "h.ckpt").write_bytes(b"h")
    (folder / "heads" / ".note.tmp").write_bytes(b"n")  # heads/ itself is no checkpoint folder
    with caplog.at_level(logging.WARNING):
        found = remove_leftovers(folder)
    expected = [
        folder / ".best.ckpt.k2j4.tmp",
        folder / ".last.ckpt.partial",
        folder / "heads" / "a" / ".h.ckpt.q9.tmp",
        folder / "heads" / "b" / ".last.ckpt.partial",
    ]
    assert found == expected
    assert messages(caplog) == [
        "removed 4 leftover(s) of an interrupted save (1.1 MB): " + ", ".join(map(str, expected))
    ]
    assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) == [
        "heads",
        "heads/.note.tmp",
        "heads/a",
        "heads/a/h.ckpt",
        "heads/b",
        "last.ckpt",
    ]


def test_a_leftover_folder_is_removed_with_its_contents_counted(tmp_path, caplog):
    staged = tmp_path / ".heads.partial"
    (staged / "sub").mkdir(parents=True)
    (staged / "a.bin").write_bytes(b"a" * 300_000)
    (staged / "sub" / "b.bin").write_bytes(b"b" * 160_000)
    with caplog.at_level(logging.WARNING):
        assert remove_leftovers(str(tmp_path)) == [staged]
    assert not staged.exists()
    assert messages(caplog) == [f"removed 1 leftover(s) of an interrupted save (0.5 MB): {staged}"]


def test_a_leftover_symlink_is_unlinked_and_its_target_kept(tmp_path, caplog):
    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / "keep.bin").write_bytes(b"k" * 200_000)
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    link = folder / ".x.ckpt.ab.tmp"
    link.symlink_to(target, target_is_directory=True)
    with caplog.at_level(logging.WARNING):
        assert remove_leftovers(folder) == [link]
    assert not link.is_symlink() and not link.exists()
    assert (target / "keep.bin").read_bytes() == b"k" * 200_000
    assert messages(caplog) == [f"removed 1 leftover(s) of an interrupted save (0.2 MB): {link}"]


def test_a_leftover_removed_meanwhile_by_another_process(tmp_path, caplog, monkeypatch):
    gone = tmp_path / ".last.ckpt.partial"
    monkeypatch.setattr(run_lock, "stale_partials", lambda place: [gone] if Path(place) == tmp_path else [])
    with caplog.at_level(logging.WARNING):
        assert remove_leftovers(tmp_path) == [gone]
    assert messages(caplog) == [f"removed 1 leftover(s) of an interrupted save (0.0 MB): {gone}"]


def test_the_size_rounds_to_a_tenth_of_a_megabyte(tmp_path, caplog):
    (tmp_path / ".a.partial").write_bytes(b"a" * 1_050_000)
    with caplog.at_level(logging.WARNING):
        remove_leftovers(tmp_path)
    assert messages(caplog) == [f"removed 1 leftover(s) of an interrupted save (1.1 MB): {tmp_path / '.a.partial'}"]


def test_the_size_counts_from_zero(tmp_path, caplog):
    (tmp_path / ".a.partial").write_bytes(b"a" * 1_049_999)  # one byte short of rounding up
    with caplog.at_level(logging.WARNING):
        remove_leftovers(tmp_path)
    assert messages(caplog) == [f"removed 1 leftover(s) of an interrupted save (1.0 MB): {tmp_path / '.a.partial'}"]


def test_a_leftover_folder_that_cannot_be_removed_does_not_stop_the_start(tmp_path, caplog, monkeypatch):
    staged = tmp_path / ".heads.partial"
    staged.mkdir()
    (staged / "a.bin").write_bytes(b"a" * 100_000)

    def refuse(path, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(os, "rmdir", refuse)
    with caplog.at_level(logging.WARNING):
        assert remove_leftovers(tmp_path) == [staged]
    monkeypatch.undo()
    assert staged.is_dir() and list(staged.iterdir()) == []  # its file removed, the folder refused
    assert messages(caplog) == [f"removed 1 leftover(s) of an interrupted save (0.1 MB): {staged}"]


@pytest.mark.parametrize("make", ["nothing", "clean", "missing", "heads-file"])
def test_no_leftovers_no_warning(tmp_path, caplog, make):
    folder = tmp_path / "checkpoints"
    if make != "missing":
        folder.mkdir()
        (folder / "last.ckpt").write_bytes(b"k")
        (folder / "partial").write_bytes(b"p")  # not hidden: no leftover
        (folder / ".hidden").write_bytes(b"h")  # hidden, no leftover suffix
    if make == "clean":
        (folder / "heads" / "h").mkdir(parents=True)
        (folder / "heads" / "h" / "last.ckpt").write_bytes(b"k")
    if make == "heads-file":
        (folder / "heads").write_bytes(b"not a folder")
    with caplog.at_level(logging.WARNING):
        assert remove_leftovers(folder) == []
    assert messages(caplog) == []
    if make != "missing":
        assert {"last.ckpt", "partial", ".hidden"} <= {p.name for p in folder.iterdir()}


# ----------------------------------------------------------------------------- RunFolderLock


def trainer(folder: Path, *, global_zero: bool = True, checkpoint_callback=None, **extra):
    broadcasts = []

    def broadcast(value):
        broadcasts.append(value)
        return value

    return SimpleNamespace(
        loggers=[],
        default_root_dir=str(folder),
        strategy=SimpleNamespace(broadcast=broadcast),
        is_global_zero=global_zero,
        checkpoint_callback=checkpoint_callback,
        broadcasts=broadcasts,
        **extra,
    )


def test_fit_setup_takes_the_lock_and_cleans_the_default_checkpoint_folder(tmp_path, caplog):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / ".last.ckpt.partial").write_bytes(b"")
    t = trainer(run)
    callback = RunFolderLock()
    with caplog.at_level(logging.WARNING):
        callback.setup(t, None, "fit")
    assert t.broadcasts == [str(run)]
    assert callback._lock == run / LOCK_NAME
    assert json.loads((run / LOCK_NAME).read_text())["pid"] == os.getpid()
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == []
    assert messages(caplog) == [
        f"removed 1 leftover(s) of an interrupted save (0.0 MB): {run / 'checkpoints' / '.last.ckpt.partial'}"
    ]
    callback.teardown(t, None, "fit")
    assert not (run / LOCK_NAME).exists() and callback._lock is None
    callback.teardown(t, None, "fit")  # a second release: nothing left to do
    assert callback._lock is None


def test_fit_setup_cleans_the_checkpoint_callbacks_own_folder(tmp_path):
    run, own = tmp_path / "run", tmp_path / "own"
    for folder in (run / "checkpoints", own):
        folder.mkdir(parents=True)
        (folder / ".last.ckpt.partial").write_bytes(b"")
    callback = RunFolderLock()
    callback.setup(trainer(run, checkpoint_callback=SimpleNamespace(dirpath=str(own))), None, "fit")
    assert sorted(p.name for p in own.iterdir()) == []
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [".last.ckpt.partial"]


def test_a_checkpoint_callback_without_a_folder_yet_means_the_default(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / ".a.partial").write_bytes(b"")
    RunFolderLock().setup(trainer(run, checkpoint_callback=SimpleNamespace(dirpath=None)), None, "fit")
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == []


def test_a_refused_lock_stops_the_setup_before_any_cleaning(tmp_path, kills):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / ".a.partial").write_bytes(b"")
    write_lock(run, pid=LIVE, host=HOST)
    callback = RunFolderLock()
    with pytest.raises(ConfigError):
        callback.setup(trainer(run), None, "fit")
    assert callback._lock is None
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [".a.partial"]


@pytest.mark.parametrize("stage", ["validate", "test", "predict"])
def test_other_stages_take_no_lock(tmp_path, stage):
    t = trainer(tmp_path)
    callback = RunFolderLock()
    callback.setup(t, None, stage)
    assert callback._lock is None and t.broadcasts == []
    assert list(tmp_path.iterdir()) == []


def test_a_fast_dev_run_takes_no_lock(tmp_path):
    t = trainer(tmp_path, fast_dev_run=True)
    callback = RunFolderLock()
    callback.setup(t, None, "fit")
    assert callback._lock is None and t.broadcasts == []
    assert list(tmp_path.iterdir()) == []


def test_a_fast_dev_run_set_off_takes_the_lock(tmp_path):
    callback = RunFolderLock()
    callback.setup(trainer(tmp_path, fast_dev_run=0), None, "fit")
    assert callback._lock == tmp_path / LOCK_NAME


def test_other_ranks_join_the_broadcast_and_take_no_lock(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / ".a.partial").write_bytes(b"")
    t = trainer(tmp_path, global_zero=False)
    callback = RunFolderLock()
    callback.setup(t, None, "fit")
    assert t.broadcasts == [str(tmp_path)]  # collective: every rank calls run_dir
    assert callback._lock is None
    assert sorted(p.name for p in tmp_path.rglob("*")) == [".a.partial", "checkpoints"]


def test_an_exception_releases_the_lock(tmp_path):
    t = trainer(tmp_path)
    callback = RunFolderLock()
    callback.setup(t, None, "fit")
    callback.on_exception(t, None, RuntimeError("boom"))
    assert not (tmp_path / LOCK_NAME).exists() and callback._lock is None
    callback.on_exception(t, None, RuntimeError("again"))
    assert callback._lock is None


def test_teardown_keeps_a_lock_another_process_took_meanwhile(tmp_path):
    t = trainer(tmp_path)
    callback = RunFolderLock()
    callback.setup(t, None, "fit")
    write_lock(tmp_path, pid=os.getpid() + 1, host=HOST)
    callback.teardown(t, None, "fit")
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid() + 1
    assert callback._lock is None


def test_teardown_without_a_setup_does_nothing(tmp_path):
    callback = RunFolderLock()
    assert callback._lock is None
    callback.teardown(trainer(tmp_path), None, "fit")
    callback.on_exception(trainer(tmp_path), None, RuntimeError("early"))
    assert callback._lock is None and list(tmp_path.iterdir()) == []
