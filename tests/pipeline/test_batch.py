import os

import pytest

import stn_stab
from stn_stab.io import probe_video
from stn_stab.pipeline.batch import batch_outputs, expand_inputs, summary_table
from stn_stab.pipeline.errors import StabilizeError

FAST = {"method": "translation-filter", "batch_size": 4}


class TestExpandInputs:
    def test_folder_and_files(self, clips, tmp_path):
        folder, paths = clips
        assert expand_inputs([folder]) == sorted(paths)
        assert expand_inputs([paths[1], folder]) == [paths[1], *sorted(paths)]

    def test_empty_folder(self, tmp_path):
        with pytest.raises(StabilizeError, match="is a folder with no video files"):
            expand_inputs([str(tmp_path)])

    def test_outputs_keep_the_names(self, clips, tmp_path):
        folder, paths = clips
        outs = [os.path.basename(out) for _, out in batch_outputs(paths, tmp_path)]
        assert outs == ["a.mp4", "b.mov", "c.mkv"]

    def test_clashing_names(self, clips, tmp_path):
        folder, paths = clips
        (tmp_path / "x").mkdir()
        other = tmp_path / "x" / "a.mp4"
        other.write_bytes(b"")
        with pytest.raises(StabilizeError, match="would both be written to"):
            batch_outputs([paths[0], str(other)], tmp_path / "out")

    def test_out_dir_is_a_file(self, clips, tmp_path):
        (tmp_path / "f").write_text("")
        with pytest.raises(StabilizeError, match="not a folder"):
            batch_outputs(clips[1], tmp_path / "f")


class TestStabilizeFiles:
    def test_a_failed_file_does_not_stop_the_others(self, clips, tmp_path):
        folder, paths = clips
        bad = tmp_path / "bad.mp4"
        bad.write_text("not a video\n")
        seen = []
        reports = stn_stab.stabilize_files([paths[0], str(bad), paths[2]], tmp_path / "out", on_report=seen.append,
                                           **FAST)
        assert [r.ok for r in reports] == [True, False, True] and len(seen) == 3
        assert reports[1].error_kind == "input" and "not a video" in reports[1].error
        assert not os.path.exists(reports[1].output)
        for report in (reports[0], reports[2]):
            assert report.frames == 8 and probe_video(report.output).num_frames == 8
            assert report.size_out == (88, 58) and report.time_s > 0  # the 10 % crop: 5 % a side, even sizes
        table = summary_table(reports)
        assert "FAILED: " in table and "a.mp4" in table and "2 stabilised, 0 skipped, 1 failed" in table

    def test_skip_existing(self, clips, tmp_path):
        folder, paths = clips
        out = tmp_path / "out"
        out.mkdir()
        (out / "a.mp4").write_bytes(b"kept")
        reports = stn_stab.stabilize_files(paths[:2], out, skip_existing=True, **FAST)
        assert reports[0].skipped and reports[0].ok and (out / "a.mp4").read_bytes() == b"kept"
        assert not reports[1].skipped and reports[1].frames == 8
        again = stn_stab.stabilize_files(paths[:2], out, skip_existing=True, **FAST)
        assert all(r.skipped for r in again)

    def test_side_outputs_are_refused(self, clips, tmp_path):
        with pytest.raises(StabilizeError, match="write one file"):
            stn_stab.stabilize_files(clips[1], tmp_path, transforms=str(tmp_path / "t.json"))

    def test_jobs(self, clips, tmp_path):
        folder, paths = clips
        one = stn_stab.stabilize_files([folder], tmp_path / "one", **FAST)
        two = stn_stab.stabilize_files([folder], tmp_path / "two", jobs=2, **FAST)
        assert [r.input for r in two] == [r.input for r in one]  # the order of the inputs, not of finishing
        assert [(r.ok, r.frames, r.size_out) for r in two] == [(r.ok, r.frames, r.size_out) for r in one]
        assert all(os.path.getsize(r.output) > 0 for r in two)


class TestStabilizeFile:
    def test_report(self, clips, tmp_path):
        out = str(tmp_path / "o.mp4")
        report = stn_stab.stabilize_file(clips[1][0], out, **FAST)
        assert report.ok and report.output == out and report.input == clips[1][0]
        assert report.frames == 8 and report.size_in == (96, 64) and report.crop == 0.1
        assert "translation" in report.system and report.warnings == []

    def test_errors_raise(self, tmp_path):
        with pytest.raises(stn_stab.StabilizeError, match="--crop"):
            stn_stab.stabilize_file(str(tmp_path / "missing.mp4"), str(tmp_path / "o.mp4"), crop=2.0)
        with pytest.raises(TypeError, match="unknown option"):
            stn_stab.stabilize_file("a.mp4", "b.mp4", speed=2)


class TestVideoIO:
    def test_round_trip(self, clips, tmp_path):
        frames, info = stn_stab.read_video(clips[1][0])
        assert frames.shape == (8, 3, 64, 96) and frames.dtype.is_floating_point
        assert info.num_frames == 8 and info.fps == pytest.approx(25.0)
        stn_stab.write_video(str(tmp_path / "copy.mp4"), frames, fps=info.fps)
        back, _ = stn_stab.read_video(str(tmp_path / "copy.mp4"))
        assert back.shape == frames.shape and float((back - frames).abs().mean()) < 0.05

    def test_bad_frames(self, tmp_path):
        import torch

        with pytest.raises(ValueError, match=r"\(T, 3, H, W\)"):
            stn_stab.write_video(str(tmp_path / "x.mp4"), torch.zeros(2, 64, 64))
