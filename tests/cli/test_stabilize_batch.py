"""``stn-stab stabilize A B C -o OUT_DIR`` and a folder as input: many files in one process."""

import os
import shutil

FAST = ("--method", "translation-filter", "--batch-size", "4")


def inputs(tmp_path, plain_mp4, names=("one.mp4", "two.mp4")):
    folder = tmp_path / "in"
    folder.mkdir()
    for name in names:
        shutil.copy(plain_mp4.path, folder / name)
    return folder


class TestManyFiles:
    def test_files_into_a_folder(self, plain_mp4, tmp_path, helpers):
        folder = inputs(tmp_path, plain_mp4)
        out = tmp_path / "out"
        result = helpers.run_main(["stabilize", str(folder / "one.mp4"), str(folder / "two.mp4"), "-o", str(out),
                                   *FAST])
        assert result.code == 0, result.err
        assert sorted(os.listdir(out)) == ["one.mp4", "two.mp4"]
        for name in ("one.mp4", "two.mp4"):
            assert len(helpers.decoded_pts(str(out / name))) == plain_mp4.num_frames
        table = result.out.splitlines()
        assert table[0].split()[:5] == ["file", "frames", "time", "(s)", "crop"]
        assert table[1].startswith("one.mp4") and " 10 " in table[1] and table[1].endswith("ok")
        assert table[-1].startswith("2 file(s): 2 stabilised, 0 skipped, 0 failed")

    def test_a_folder_as_input(self, plain_mp4, tmp_path, helpers):
        folder = inputs(tmp_path, plain_mp4, ("a.mp4", "b.mkv"))
        (folder / "notes.txt").write_text("not a video, not taken\n")
        result = helpers.run_main(["stabilize", str(folder), "-o", str(tmp_path / "out"), "--quiet", *FAST])
        assert result.code == 0 and result.out == "" and result.err == ""
        assert sorted(os.listdir(tmp_path / "out")) == ["a.mp4", "b.mkv"]

    def test_a_failed_file_is_reported_and_the_others_go_on(self, plain_mp4, tmp_path, helpers):
        folder = inputs(tmp_path, plain_mp4, ("a.mp4", "c.mp4"))
        (folder / "b.mp4").write_text("not a video\n")
        result = helpers.run_main(["stabilize", str(folder), "-o", str(tmp_path / "out"), *FAST])
        assert result.code == 2
        messages = [line for line in result.err_lines if line.startswith("stn-stab:")]  # not the progress bar's
        assert len(messages) == 1 and messages[0].startswith(f"stn-stab: error: {folder / 'b.mp4'}: not a video")
        assert sorted(os.listdir(tmp_path / "out")) == ["a.mp4", "c.mp4"]
        assert "FAILED" in result.out and "2 stabilised, 0 skipped, 1 failed" in result.out

    def test_skip_existing(self, plain_mp4, tmp_path, helpers):
        folder = inputs(tmp_path, plain_mp4)
        out = tmp_path / "out"
        out.mkdir()
        (out / "one.mp4").write_bytes(b"kept")
        result = helpers.run_main(["stabilize", str(folder), "-o", str(out), "--skip-existing", *FAST])
        assert result.code == 0, result.err
        assert (out / "one.mp4").read_bytes() == b"kept"
        assert "skipped (exists)" in result.out and "1 stabilised, 1 skipped" in result.out
        assert len(helpers.decoded_pts(str(out / "two.mp4"))) == plain_mp4.num_frames

    def test_jobs(self, plain_mp4, tmp_path, helpers):
        folder = inputs(tmp_path, plain_mp4)
        result = helpers.run_main(["stabilize", str(folder), "-o", str(tmp_path / "out"), "--jobs", "2", "--quiet",
                                   *FAST])
        assert result.code == 0, result.err
        assert sorted(os.listdir(tmp_path / "out")) == ["one.mp4", "two.mp4"]

    def test_bad_arguments(self, plain_mp4, tmp_path, helpers):
        folder = inputs(tmp_path, plain_mp4)
        for extra, fragment in ((["--jobs", "0"], "--jobs must be >= 1"),
                                (["--transforms", str(tmp_path / "t.json")], "write one file"),
                                (["--crop", "0.95"], "--crop must be in [0, 0.9)")):
            result = helpers.run_main(["stabilize", str(folder), "-o", str(tmp_path / "out"), *extra])
            helpers.assert_one_line_error(result, fragment)
        (tmp_path / "file").write_text("")
        helpers.assert_one_line_error(helpers.run_main(["stabilize", str(folder), "-o", str(tmp_path / "file")]),
                                      "not a folder")
        assert not os.path.exists(tmp_path / "out")

    def test_one_input_is_unchanged(self, plain_mp4, tmp_path, helpers):
        # one file in, -o the output file (not a folder), and its one summary line
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), *FAST[:2], quiet=False)
        assert result.code == 0 and result.out.startswith(f"{tmp_path / 'o.mp4'}: 10 frames, 96x72 -> ")
        assert len(result.out.splitlines()) == 1
