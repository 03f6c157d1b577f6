import errno
import json
import os
import re
import signal
import stat
import subprocess
import sys
import time

import pytest
import torch

from stn_stab.io.atomic import (
    LEGACY_STALE_AFTER_S,
    AtomicOutputFile,
    _host_tag,
    temporary_name,
    write_json_atomically,
)
from stn_stab.io.errors import OutputPathError, OutputWriteError
from stn_stab.io.video import VideoWriter


class TestTemporaryName:
    def test_hidden_same_folder_same_extension(self, tmp_path):
        name = temporary_name(str(tmp_path / "clip.mp4"), "ab12")
        assert name == str(tmp_path / ".clip.tmp-ab12.mp4")

    def test_relative_target(self, tmp_path, monkeypatch):
        monkeypatch.chdir(tmp_path)
        assert temporary_name("out.mkv", "x") == os.path.join(str(tmp_path), ".out.tmp-x.mkv")


class TestAtomicOutputFile:
    def test_reserves_a_unique_hidden_file(self, tmp_path):
        first = AtomicOutputFile(str(tmp_path / "out.mp4"))
        second = AtomicOutputFile(str(tmp_path / "out.mp4"))
        assert first.temp_path != second.temp_path
        for out in (first, second):
            name = os.path.basename(out.temp_path)
            assert name.startswith(".out.tmp-") and name.endswith(".mp4")
            assert os.path.dirname(out.temp_path) == str(tmp_path)
            assert os.path.exists(out.temp_path)
        assert not os.path.exists(tmp_path / "out.mp4")

    def test_normal_permissions(self, tmp_path):
        out = AtomicOutputFile(str(tmp_path / "out.mp4"))
        umask = os.umask(0)
        os.umask(umask)
        assert stat.S_IMODE(os.stat(out.temp_path).st_mode) == 0o666 & ~umask

    def test_commit_replaces_target(self, tmp_path):
        target = tmp_path / "out.mp4"
        target.write_bytes(b"old")
        out = AtomicOutputFile(str(target))
        with open(out.temp_path, "wb") as handle:
            handle.write(b"new")
        assert target.read_bytes() == b"old"  # untouched until commit
        out.commit()
        assert target.read_bytes() == b"new" and out.done
        assert os.listdir(tmp_path) == ["out.mp4"]
        with pytest.raises(RuntimeError):
            out.commit()

    def test_discard_leaves_target(self, tmp_path):
        target = tmp_path / "out.mp4"
        target.write_bytes(b"old")
        out = AtomicOutputFile(str(target))
        out.discard()
        out.discard()  # idempotent
        assert target.read_bytes() == b"old"
        assert os.listdir(tmp_path) == ["out.mp4"]

    def test_uncreatable_temporary_file_names_the_target(self, tmp_path, monkeypatch):
        # running as root defeats chmod, so the OS's refusal is simulated; the real case is /proc
        def refuse(path, flags, mode=0o777):
            raise PermissionError(13, "Permission denied", path)

        monkeypatch.setattr(os, "open", refuse)
        target = str(tmp_path / "out.mp4")
        with pytest.raises(OutputPathError) as caught:
            AtomicOutputFile(target)
        assert str(caught.value) == f"{target}: cannot create a file in {tmp_path} (Permission denied)"
        assert isinstance(caught.value, OSError)

    def test_missing_folder(self, tmp_path):
        target = str(tmp_path / "missing" / "out.mp4")
        with pytest.raises(OutputPathError, match="cannot create a file in .*missing .No such file or directory"):
            AtomicOutputFile(target)

    def test_discard_after_temp_vanished(self, tmp_path):
        out = AtomicOutputFile(str(tmp_path / "out.mp4"))
        os.remove(out.temp_path)
        out.discard()
        assert os.listdir(tmp_path) == []


class TestWriteJsonAtomically:
    def test_writes_and_leaves_no_temporary(self, tmp_path):
        path = tmp_path / "r.json"
        write_json_atomically(path, {"a": [1, 2.5, None]})
        assert json.loads(path.read_text()) == {"a": [1, 2.5, None]}
        assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]

    def test_nan_is_refused_and_the_old_file_kept(self, tmp_path):
        path = tmp_path / "r.json"
        path.write_text("old")
        with pytest.raises(ValueError):
            write_json_atomically(path, {"a": float("nan")})
        assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def _dead_pid() -> int:
    """The pid of a process that has ended (and been reaped)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


class TestStaleTemporaries:
    """A temporary file a killed writer left behind is removed by the next writer of the same target."""

    def test_name_holds_pid_and_host(self, tmp_path):
        out = AtomicOutputFile(str(tmp_path / "out.mp4"))
        name = os.path.basename(out.temp_path)
        assert re.fullmatch(rf"\.out\.tmp-{os.getpid()}-{_host_tag()}-[0-9a-f]{{8}}\.mp4", name)
        out.discard()

    def test_only_dead_writers_of_the_same_target_are_removed(self, tmp_path):
        dead, host = _dead_pid(), _host_tag()
        names = {
            "stale": f".out.tmp-{dead}-{host}-0badc0de.mp4",
            "alive": f".out.tmp-{os.getpid()}-{host}-0badc0de.mp4",  # a writer still running (this one)
            "elsewhere": f".out.tmp-{dead}-00000000-0badc0de.mp4",  # another machine's: cannot be checked
            "other_target": f".other.tmp-{dead}-{host}-0badc0de.mp4",
            "other_ext": f".out.tmp-{dead}-{host}-0badc0de.mkv",
            "legacy_old": ".out.tmp-0badc0de.mp4",  # the naming without a pid, untouched for two days
            "legacy_new": ".out.tmp-0ddba11a.mp4",
            "user_file": ".out.tmp-notes.mp4",
        }
        for name in names.values():
            (tmp_path / name).write_bytes(b"partial")
        two_days_ago = time.time() - 2 * LEGACY_STALE_AFTER_S
        os.utime(tmp_path / names["legacy_old"], (two_days_ago, two_days_ago))
        out = AtomicOutputFile(str(tmp_path / "out.mp4"))
        left = set(os.listdir(tmp_path)) - {os.path.basename(out.temp_path)}
        assert left == set(names.values()) - {names["stale"], names["legacy_old"]}
        out.discard()

    def test_sigkill_then_rerun_leaves_nothing_behind(self, tmp_path, square_mp4):
        target = str(tmp_path / "out.mp4")
        script = (
            "import sys, time, torch\n"
            "from stn_stab.io.video import VideoWriter\n"
            f"with VideoWriter({target!r}, 25, 64, 48, audio_from=None) as writer:\n"
            "    writer.write(torch.rand(4, 3, 48, 64))\n"
            "    print('writing', flush=True)\n"
            "    time.sleep(60)\n"
        )
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
        child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=env, text=True)
        try:
            assert child.stdout.readline().strip() == "writing"
            os.kill(child.pid, signal.SIGKILL)
            child.wait(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        leftover = os.listdir(tmp_path)
        assert len(leftover) == 1 and leftover[0].startswith(f".out.tmp-{child.pid}-")  # what SIGKILL leaves
        with VideoWriter(target, 25, 64, 48) as writer:  # the re-run
            writer.write(torch.rand(2, 3, 48, 64))
        assert os.listdir(tmp_path) == ["out.mp4"]


class TestErrorsNameTheTarget:
    """Errors of writing name the file the caller asked for, never the temporary one."""

    def test_no_space_while_writing_json(self, tmp_path, monkeypatch):
        def no_space(*args, **kwargs):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(json, "dump", no_space)
        target = str(tmp_path / "r.json")
        with pytest.raises(OutputWriteError) as caught:
            write_json_atomically(target, {"a": 1})
        assert str(caught.value) == f"{target}: cannot write (no space left on the device)"
        assert caught.value.errno == errno.ENOSPC and isinstance(caught.value, OSError)
        assert os.listdir(tmp_path) == []

    def test_errors_named_block(self, tmp_path):
        out = AtomicOutputFile(str(tmp_path / "t.csv"))
        with pytest.raises(OutputWriteError, match=r"t\.csv: cannot write") as caught:
            with out.errors_named(), open(out.temp_path, "w") as handle:
                handle.write("x")
                raise OSError(errno.EIO, "Input/output error", out.temp_path)
        assert ".tmp-" not in str(caught.value)
        out.discard()

    def test_no_space_when_creating(self, tmp_path, monkeypatch):
        def no_space(path, flags, mode=0o777):
            raise OSError(errno.ENOSPC, "No space left on device", path)

        monkeypatch.setattr(os, "open", no_space)
        target = str(tmp_path / "out.mp4")
        with pytest.raises(OutputWriteError, match="out.mp4: cannot write .no space left on the device.$"):
            AtomicOutputFile(target)

    def test_failed_rename(self, tmp_path):
        target = tmp_path / "out.mp4"
        out = AtomicOutputFile(str(target))
        target.mkdir()  # the target became a folder meanwhile
        (target / "x").write_bytes(b"")
        with pytest.raises(OutputWriteError, match=r"out\.mp4: cannot replace it") as caught:
            out.commit()
        assert ".tmp-" not in str(caught.value)
        out.discard()
