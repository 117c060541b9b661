"""Atomic output: flushed before the rename, directories swapped without a moment of absence, missing parents
refused unless asked, a bad output location refused before any work."""

import os
from pathlib import Path

import pytest

from tubedagger import io_utils
from tubedagger.io_utils import MissingParentError, atomic_directory, atomic_output, check_output


@pytest.fixture
def fsyncs(monkeypatch):
    calls = []
    real = io_utils.fsync_path
    monkeypatch.setattr(io_utils, "fsync_path", lambda path: (calls.append(os.fspath(path)), real(path)))
    return calls


def test_a_file_is_flushed_before_its_rename_and_the_folder_after(tmp_path, fsyncs, monkeypatch):
    order = []
    real_replace = os.replace
    monkeypatch.setattr(io_utils.os, "replace", lambda a, b: (order.append(("rename", len(fsyncs))), real_replace(a, b)))
    with atomic_output(tmp_path / "f.txt") as tmp:
        open(tmp, "w").write("data")
    assert (tmp_path / "f.txt").read_text() == "data"
    assert fsyncs[0].endswith(".tmp") and order == [("rename", 1)] and fsyncs[1] == str(tmp_path)
    assert sorted(os.listdir(tmp_path)) == ["f.txt"]


def test_a_file_written_once_is_never_clobbered(tmp_path):
    with atomic_output(tmp_path / "f", overwrite=False) as tmp:
        open(tmp, "w").write("first")
    with pytest.raises(FileExistsError):
        with atomic_output(tmp_path / "f", overwrite=False) as tmp:
            open(tmp, "w").write("second")
    assert (tmp_path / "f").read_text() == "first" and os.listdir(tmp_path) == ["f"]


def test_a_directory_is_swapped_in_one_step_and_flushed(tmp_path, fsyncs, monkeypatch):
    with atomic_directory(tmp_path / "d") as tmp:
        (tmp / "a").write_text("old")
    swaps = []
    real = io_utils.exchange_paths
    monkeypatch.setattr(io_utils, "exchange_paths", lambda a, b: swaps.append(real(a, b)) or swaps[-1])
    with atomic_directory(tmp_path / "d", overwrite=True) as tmp:
        (tmp / "b").write_text("new")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "c").write_text("new")
    assert sorted(os.listdir(tmp_path / "d")) == ["b", "sub"] and os.listdir(tmp_path) == ["d"]
    assert any(f.endswith(os.path.join("sub", "c")) for f in fsyncs)  # every file of the new tree
    if swaps != [True]:
        pytest.skip("this filesystem has no renameat2 RENAME_EXCHANGE (the two-rename fallback is tested below)")


def test_without_an_atomic_swap_the_old_directory_is_kept_until_the_new_one_is_in(tmp_path, monkeypatch):
    monkeypatch.setattr(io_utils, "exchange_paths", lambda a, b: False)
    with atomic_directory(tmp_path / "d") as tmp:
        (tmp / "a").write_text("old")
    real_replace = os.replace
    calls = []

    def failing_second_rename(a, b):
        calls.append((a, b))
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        real_replace(a, b)

    monkeypatch.setattr(io_utils.os, "replace", failing_second_rename)
    with pytest.raises(OSError, match="No space"):
        with atomic_directory(tmp_path / "d", overwrite=True) as tmp:
            (tmp / "b").write_text("new")
    assert os.listdir(tmp_path / "d") == ["a"]  # put back
    monkeypatch.setattr(io_utils.os, "replace", real_replace)
    with atomic_directory(tmp_path / "d", overwrite=True) as tmp:
        (tmp / "b").write_text("new")
    assert os.listdir(tmp_path / "d") == ["b"]
    assert sorted(p for p in os.listdir(tmp_path) if not p.endswith(".old")) == ["d"]


def test_an_interrupted_write_leaves_nothing(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(tmp_path / "d") as tmp:
            (tmp / "a").write_text("half")
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        with atomic_output(tmp_path / "f") as tmp:
            open(tmp, "w").write("half")
            raise KeyboardInterrupt
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("case, kind, expected, match", [
    ("missing-parent", "file", MissingParentError, "folder {tmp}/typo does not exist; create it first"),
    ("is-folder", "file", ValueError, "is a folder; give a file path"),
    ("is-file", "folder", ValueError, "is a file, not a folder"),
    ("parent-is-file", "file", ValueError, "{tmp}/file is a file, not a folder"),
    ("exists", "file", FileExistsError, "already exists; pass --overwrite"),
])
def test_check_output_refuses_a_bad_location_and_changes_nothing(tmp_path, case, kind, expected, match):
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("mine")
    path = {"missing-parent": tmp_path / "typo" / "deeper" / "out.npz", "is-folder": tmp_path / "folder",
            "is-file": tmp_path / "file", "parent-is-file": tmp_path / "file" / "out.npz",
            "exists": tmp_path / "file"}[case]
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(expected, match=match.format(tmp=tmp_path)):
        check_output(path, kind=kind)
    assert sorted(os.listdir(tmp_path)) == before and (tmp_path / "file").read_text() == "mine"


def test_check_output_names_an_unwritable_folder(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user who may write anywhere (root)")
        with pytest.raises(PermissionError) as info:
            check_output(locked / "out.npz", kind="file")
        assert info.value.filename == str(locked)
    finally:
        locked.chmod(0o700)


def test_missing_parents_are_made_only_when_asked(tmp_path):
    with pytest.raises(MissingParentError):
        with atomic_output(tmp_path / "a" / "b" / "f", parents=False):
            pass
    with pytest.raises(MissingParentError):
        with atomic_directory(tmp_path / "a" / "d", parents=False):
            pass
    assert os.listdir(tmp_path) == []
    with atomic_output(tmp_path / "a" / "b" / "f", parents=True) as tmp:
        open(tmp, "w").write("x")
    assert (tmp_path / "a" / "b" / "f").read_text() == "x"


KILLED_WRITER = (
    "import sys, time\n"
    "from tubedagger.io_utils import {fn}\n"
    "with {fn}(sys.argv[1]) as tmp:\n"
    "    print(tmp, flush=True)\n"
    "    time.sleep(600)\n"
)


@pytest.mark.parametrize("fn", ["atomic_directory", "atomic_output"])
def test_the_staging_of_a_killed_writer_is_removed_by_the_next_write_with_one_line(tmp_path, capsys, fn):
    """SIGKILL inside the write leaves the hidden staging sibling; the next write to the same path removes
    it and says so. A live writer's staging and an `.old` kept by an interrupted replace are left alone."""
    import signal
    import subprocess
    import sys

    target = tmp_path / "out"
    writer = subprocess.Popen([sys.executable, "-c", KILLED_WRITER.format(fn=fn), str(target)],
                              stdout=subprocess.PIPE, text=True)
    staging = Path(writer.stdout.readline().strip())
    live = subprocess.Popen([sys.executable, "-c", KILLED_WRITER.format(fn=fn), str(target)],
                            stdout=subprocess.PIPE, text=True)
    live_staging = Path(live.stdout.readline().strip())
    writer.send_signal(signal.SIGKILL)
    writer.wait()
    kept = tmp_path / ".out.abc.old"
    kept.mkdir()
    assert staging.exists() and staging.name.startswith(f".out.{writer.pid}.")
    try:
        with (atomic_directory if fn == "atomic_directory" else atomic_output)(target) as tmp:
            Path(tmp, "f").write_text("new") if fn == "atomic_directory" else Path(tmp).write_text("new")
        err = capsys.readouterr().err
        assert not staging.exists() and live_staging.exists() and kept.exists()
        assert f"removed {staging}, left half-written by an interrupted run (process {writer.pid})" in err
        assert f"{kept} holds an earlier out" in err
    finally:
        live.kill()
        live.wait()


def test_a_full_disk_names_the_output(tmp_path):
    import errno

    def full(tmp):
        raise OSError(errno.ENOSPC, "No space left on device")

    for writer, fill in ((atomic_output, full), (atomic_directory, full)):
        with pytest.raises(OSError) as caught, writer(tmp_path / "out") as tmp:
            fill(tmp)
        assert caught.value.filename == str(tmp_path / "out") and caught.value.errno == errno.ENOSPC
        assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out.*"))
