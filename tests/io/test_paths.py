import os

import pytest

from stn_stab.io.atomic import AtomicOutputFile
from stn_stab.io.errors import OutputExistsError, OutputPathError, VideoError
from stn_stab.io.paths import (
    SUPPORTED_OUTPUT_EXTENSIONS,
    check_output_path,
    check_output_target,
    check_overwrite,
    check_writable_file,
)


@pytest.fixture
def input_video(tmp_path):
    path = tmp_path / "input.mp4"
    path.write_bytes(b"not inspected")
    return str(path)


class TestCheckOutputPath:
    def test_valid(self, tmp_path, input_video):
        check_output_path(input_video, str(tmp_path / "output.mp4"))
        check_output_path(input_video, str(tmp_path / "output.MKV"))  # case-insensitive extension

    def test_existing_output_is_allowed(self, tmp_path, input_video):
        existing = tmp_path / "old.mov"
        existing.write_bytes(b"x")
        check_output_path(input_video, str(existing))

    def test_same_path(self, input_video):
        with pytest.raises(OutputPathError, match="output is the input file itself") as caught:
            check_output_path(input_video, input_video)
        assert str(caught.value).count("\n") == 0

    def test_same_file_other_spelling(self, tmp_path, input_video, monkeypatch):
        monkeypatch.chdir(tmp_path)
        with pytest.raises(OutputPathError, match="input file itself"):
            check_output_path(input_video, "./sub/../input.mp4")

    def test_symlink_to_input(self, tmp_path, input_video):
        link = tmp_path / "link.mp4"
        os.symlink(input_video, link)
        with pytest.raises(OutputPathError, match="input file itself"):
            check_output_path(input_video, str(link))

    def test_hard_link_to_input(self, tmp_path, input_video):
        link = tmp_path / "hard.mp4"
        try:
            os.link(input_video, link)
        except OSError as err:
            pytest.skip(f"no hard links here: {err}")
        with pytest.raises(OutputPathError, match="input file itself"):
            check_output_path(input_video, str(link))

    @pytest.mark.parametrize("name", ["out.avi", "out.txt", "out", "out.mp4.part", "out.webm"])
    def test_unsupported_extension(self, tmp_path, input_video, name):
        with pytest.raises(OutputPathError, match="unsupported output extension"):
            check_output_path(input_video, str(tmp_path / name))

    def test_missing_folder(self, tmp_path, input_video):
        with pytest.raises(OutputPathError, match="does not exist"):
            check_output_path(input_video, str(tmp_path / "missing" / "out.mp4"))

    def test_parent_is_a_file(self, tmp_path, input_video):
        with pytest.raises(OutputPathError, match="is not a folder"):
            check_output_path(input_video, os.path.join(input_video, "out.mp4"))

    def test_output_is_a_folder(self, tmp_path, input_video):
        folder = tmp_path / "folder.mp4"
        folder.mkdir()
        with pytest.raises(OutputPathError, match="is a folder"):
            check_output_path(input_video, str(folder))

    def test_unwritable_folder(self, tmp_path, input_video, monkeypatch):
        real_access = os.access
        target_folder = str(tmp_path / "locked")
        os.mkdir(target_folder)

        def access(path, mode):
            return False if path == target_folder else real_access(path, mode)

        monkeypatch.setattr(os, "access", access)
        with pytest.raises(OutputPathError, match="not writable"):
            check_output_path(input_video, os.path.join(target_folder, "out.mp4"))

    @pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root may write anywhere")
    def test_unwritable_folder_for_real(self, tmp_path, input_video):
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            with pytest.raises(OutputPathError, match="not writable"):
                check_output_path(input_video, str(locked / "out.mp4"))
        finally:
            locked.chmod(0o700)

    def test_error_is_catchable_broadly(self, input_video):
        with pytest.raises(OutputPathError) as caught:
            check_output_path(input_video, input_video)
        assert isinstance(caught.value, VideoError)
        assert isinstance(caught.value, ValueError) and isinstance(caught.value, OSError)

    def test_missing_input_is_not_checked_here(self, tmp_path):
        check_output_path(str(tmp_path / "missing.mp4"), str(tmp_path / "out.mp4"))


class TestCheckOutputTarget:
    @pytest.mark.parametrize("ext", SUPPORTED_OUTPUT_EXTENSIONS)
    def test_supported(self, tmp_path, ext):
        check_output_target(str(tmp_path / f"out{ext}"))

    def test_relative_path_in_current_folder(self, tmp_path, monkeypatch):
        monkeypatch.chdir(tmp_path)
        check_output_target("out.mp4")

    def test_unsupported(self, tmp_path):
        with pytest.raises(OutputPathError, match=r"out.gif: unsupported output extension \(.gif\)"):
            check_output_target(str(tmp_path / "out.gif"))


class TestOverwritePolicy:
    """An existing output is replaced only where overwrite is allowed (ffmpeg's -y; -n never replaces)."""

    def test_existing_output_refused(self, tmp_path):
        source, output = tmp_path / "in.mp4", tmp_path / "out.mp4"
        source.write_bytes(b"in")
        output.write_bytes(b"old")
        with pytest.raises(OutputExistsError, match=r"out\.mp4: exists already") as caught:
            check_output_path(str(source), str(output), overwrite=False)
        assert isinstance(caught.value, OutputPathError) and isinstance(caught.value, FileExistsError)
        check_output_path(str(source), str(output), overwrite=True)
        check_output_path(str(source), str(output))  # the library's default replaces, as open(path, "w")
        check_output_path(str(source), str(tmp_path / "new.mp4"), overwrite=False)

    def test_dangling_symlink_counts_as_existing(self, tmp_path):
        link = tmp_path / "out.mp4"
        link.symlink_to(tmp_path / "nowhere.mp4")
        with pytest.raises(OutputExistsError):
            check_output_target(str(link), overwrite=False)

    def test_side_file(self, tmp_path):
        (tmp_path / "t.json").write_text("{}")
        with pytest.raises(OutputExistsError):
            check_writable_file(str(tmp_path / "t.json"), overwrite=False)

    def test_not_a_bool(self, tmp_path):
        with pytest.raises(TypeError, match="overwrite"):
            check_overwrite(str(tmp_path / "x.mp4"), "no")

    def test_writer_refuses_and_keeps_the_file(self, tmp_path):
        import torch

        from stn_stab.io.video import VideoWriter

        output = tmp_path / "out.mp4"
        output.write_bytes(b"old")
        with pytest.raises(OutputExistsError):
            VideoWriter(str(output), 25, 64, 48, overwrite=False)
        assert output.read_bytes() == b"old" and os.listdir(tmp_path) == ["out.mp4"]
        with VideoWriter(str(output), 25, 64, 48, overwrite=True) as writer:
            writer.write(torch.zeros(2, 3, 48, 64))
        assert output.read_bytes() != b"old"

    def test_a_file_appearing_while_writing_is_not_replaced(self, tmp_path):
        target = tmp_path / "out.mp4"
        out = AtomicOutputFile(str(target), overwrite=False)
        open(out.temp_path, "wb").write(b"new")
        target.write_bytes(b"someone else's")  # created after the check, before the commit
        with pytest.raises(OutputExistsError, match="appeared while it was being written"):
            out.commit()
        out.discard()
        assert target.read_bytes() == b"someone else's" and os.listdir(tmp_path) == ["out.mp4"]

    def test_commit_without_overwrite(self, tmp_path):
        target = tmp_path / "out.mp4"
        out = AtomicOutputFile(str(target), overwrite=False)
        open(out.temp_path, "wb").write(b"new")
        out.commit()
        assert target.read_bytes() == b"new" and os.listdir(tmp_path) == ["out.mp4"]
