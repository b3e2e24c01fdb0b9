"""Runs that share a folder: one at a time (a lock with the owner's pid), each writing
a partial file of its own, and a refused run touches nothing."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from jtservo.cli import EXIT_BAD_INPUT, main
from jtservo.record.folder import LOCK_NAME, FolderBusyError, FolderLock
from jtservo.record.reader import RunReader
from jtservo.record.system import RunRecord


def test_a_second_lock_on_a_folder_is_refused_with_the_owners_pid(tmp_path):
    with FolderLock(tmp_path):
        with pytest.raises(FolderBusyError, match=f"pid {os.getpid()}"):
            FolderLock(tmp_path).acquire()
    FolderLock(tmp_path).acquire()  # released: free again


def test_a_dead_owner_leaves_no_stale_lock(tmp_path):
    # A process that takes the lock and is killed: the kernel releases it.
    code = (
        "import os, sys; from jtservo.record.folder import FolderLock; "
        f"FolderLock({str(tmp_path)!r}).acquire(); os.kill(os.getpid(), 9)"
    )
    subprocess.run([sys.executable, "-c", code], check=False, timeout=60)
    assert (tmp_path / LOCK_NAME).exists()
    FolderLock(tmp_path).acquire()


def test_two_records_of_one_path_write_files_of_their_own(tmp_path):
    a = RunRecord(tmp_path / "run.mcap", "a")
    b = RunRecord(tmp_path / "run.mcap", "b")
    assert a.partial != b.partial and a.partial.exists() and b.partial.exists()
    b.discard()  # a refused run removes its own partial file only
    assert a.partial.exists()
    a.close()
    with RunReader(tmp_path / "run.mcap") as r:
        assert r.metadata()["run"]["command"] == "a"
    assert not list(tmp_path.glob("*.partial"))


def test_a_run_into_a_busy_folder_is_refused_and_touches_nothing(tmp_path, capsys):
    argv = ["move", "--offset", "0", "0.05", "0", "--duration", "1", "--out", str(tmp_path)]
    assert main(argv) == 0
    assert (tmp_path / "run.mcap").exists()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    capsys.readouterr()
    with FolderLock(tmp_path):  # another run holds the folder
        code = main(argv)
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--out" in err and f"pid {os.getpid()}" in err
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert set(after) == set(before)
    assert {k: v for k, v in after.items() if k != LOCK_NAME} == {
        k: v for k, v in before.items() if k != LOCK_NAME
    }
