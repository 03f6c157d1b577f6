import os

import pytest

from stn_stab.io.errors import OutputPathError, VideoError
from stn_stab.io.paths import SUPPORTED_OUTPUT_EXTENSIONS, check_output_path, check_output_target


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
