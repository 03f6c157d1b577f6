import json
import os
import stat

import pytest

from stn_stab.io.atomic import AtomicOutputFile, temporary_name, write_json_atomically
from stn_stab.io.errors import OutputPathError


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
