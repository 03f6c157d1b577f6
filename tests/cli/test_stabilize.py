"""``stn-stab stabilize``: what the output keeps, the side outputs, and every kind of bad input.

Every run goes through ``helpers.run_stabilize``, which also checks that the input file is byte-identical
afterwards and that no temporary file is left next to the output.
"""

import csv
import json
import math
import os
import re
import struct
import subprocess
import sys
from fractions import Fraction

import av
import cv2
import numpy as np
import pytest
import torch

from stn_stab import motion_input, streaming
from stn_stab.io import probe_video
from stn_stab.motion.estimator import MotionEstimator
from stn_stab.pipeline import file as pipeline_file

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# render failures are simulated in streaming.render_i420: the CPU render of every even-sized clip
TRANSLATE = ("--method", "translation-filter")


def decode_rgb(path):
    """Reference decoder: (T, H, W, 3) uint8 with plain PyAV."""
    with av.open(path) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])


def png_size(path):
    """(width, height) from the IHDR chunk of a PNG file; checks the signature and the IEND chunk too."""
    with open(path, "rb") as handle:
        data = handle.read()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR"
    assert data[-8:-4] == b"IEND"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def full_run(full_mp4, tmp_path_factory, helpers):
    """One run on the VFR + audio + rotation clip, with JSON transforms and a plot."""
    folder = tmp_path_factory.mktemp("full_run")
    output, transforms, plot = (str(folder / name) for name in ("out.mp4", "transforms.json", "path.png"))
    # a warp system, so that frames can be checked against the written sub-pixel corrections
    result = helpers.run_stabilize(full_mp4.path, output, "--method", "similarity-filter", "--filter", "gaussian",
                                   "--level", "20", "--transforms", transforms, "--plot", plot, quiet=False)
    result.output, result.transforms, result.plot = output, transforms, plot
    return result


class TestOutput:
    def test_exit_code_and_summary(self, full_run):
        assert full_run.code == 0, full_run.err
        assert full_run.out.startswith(f"{full_run.output}: 12 frames, 96x72 -> 88x66, ")
        assert full_run.out.endswith(", audio kept\n") and full_run.out.count("\n") == 1  # bars: stderr

    def test_progress_bars_on_stderr(self, full_run):
        assert "1/2 motion" in full_run.err
        assert "2/2 render" in full_run.err
        assert "stn-stab:" not in full_run.err  # neither an error nor a warning

    def test_frame_count(self, full_run, full_mp4):
        assert probe_video(full_run.output).num_frames == full_mp4.num_frames
        assert decode_rgb(full_run.output).shape[0] == full_mp4.num_frames

    def test_vfr_timestamps_kept(self, full_run, full_mp4, helpers):
        assert probe_video(full_run.output).time_base == full_mp4.time_base
        assert helpers.decoded_pts(full_run.output) == full_mp4.pts == helpers.vfr_pts

    def test_audio_kept(self, full_run, full_mp4, helpers):
        source, kept = helpers.audio_facts(full_mp4.path), helpers.audio_facts(full_run.output)
        assert kept is not None
        assert kept.codec == source.codec == "aac"
        assert kept.duration == pytest.approx(source.duration, abs=0.05)

    def test_rotation_kept(self, full_run):
        assert probe_video(full_run.output).rotation == 90

    def test_pixel_shape_kept(self, full_run, full_mp4):
        assert probe_video(full_mp4.path).sample_aspect_ratio == Fraction(8, 9)
        assert probe_video(full_run.output).sample_aspect_ratio == Fraction(8, 9)

    def test_size_is_the_even_crop(self, full_run):
        # 5 % per side: floor(4.8) = 4 columns and floor(3.6) = 3 rows each side -> 88 x 66 (both even)
        frames = decode_rgb(full_run.output)
        assert frames.shape[1:] == (66, 88, 3)

    def test_frames_are_the_warps_of_the_transforms(self, full_run, full_mp4):
        # reference: OpenCV warps each input frame by its correction from the JSON, then crops 4 / 3 px
        with open(full_run.transforms) as handle:
            corrections = [np.array(f["correction"]).reshape(3, 3) for f in json.load(handle)["frames"]]
        crop = np.array([[1.0, 0.0, -4.0], [0.0, 1.0, -3.0], [0.0, 0.0, 1.0]])
        out = decode_rgb(full_run.output).astype(np.float64)
        src = decode_rgb(full_mp4.path)
        assert out.std() > 10  # a textured picture, not a flat or black one
        assert max(abs(c[0, 2]) for c in corrections) > 1.0  # the frames do move
        for t, correction in enumerate(corrections):
            homo = crop @ correction
            expected = cv2.warpPerspective(src[t], homo, (88, 66), flags=cv2.INTER_LINEAR).astype(np.float64)
            inside = cv2.warpPerspective(np.ones(src.shape[1:3], np.uint8), homo, (88, 66), flags=cv2.INTER_NEAREST)
            inside = cv2.erode(inside, np.ones((5, 5), np.uint8)).astype(bool)
            assert inside.mean() > 0.6
            error = np.abs(out[t] - expected)[inside].mean()
            assert error < 6.0  # H.264 at crf 18 twice, 4:2:0 chroma on a 96x72 frame
            # one pixel off is already far worse: the frames follow the written corrections to sub-pixel
            assert np.abs(out[t] - np.roll(expected, 1, axis=1))[inside].mean() > 2 * error

    def test_transforms_json(self, full_run, full_mp4):
        with open(full_run.transforms) as handle:
            data = json.load(handle)
        frames = data["frames"]
        assert data["num_frames"] == len(frames) == full_mp4.num_frames
        assert [f["frame"] for f in frames] == list(range(full_mp4.num_frames))
        assert [f["pts"] for f in frames] == full_mp4.pts
        assert frames[3]["time_s"] == pytest.approx(full_mp4.pts[3] / 12800)
        assert data["time_base"] == "1/12800"
        for entry in frames:
            assert len(entry["correction"]) == 9 and all(math.isfinite(v) for v in entry["correction"])
            assert entry["correction"][8] == pytest.approx(1.0)
        # the raw path starts at frame 0 itself; the scene pans right by ~1 px a frame, so x drifts
        assert frames[0]["raw_x"] == frames[0]["raw_y"] == frames[0]["raw_angle"] == 0.0
        assert abs(frames[-1]["raw_x"]) > 1.0

    def test_smoothed_path_is_smooth(self, full_run):
        with open(full_run.transforms) as handle:
            frames = json.load(handle)["frames"]
        for axis in ("x", "y", "angle"):
            raw = np.array([f[f"raw_{axis}"] for f in frames])
            smooth = np.array([f[f"smooth_{axis}"] for f in frames])
            # the clip shakes back and forth every frame: the second differences of the raw path are large
            assert np.abs(np.diff(smooth, 2)).mean() < 0.2 * np.abs(np.diff(raw, 2)).mean(), axis

    def test_output_is_steadier_than_input(self, full_run, full_mp4):
        # frame-to-frame change on the common centre: the +-3 px shake is gone, only the slow pan is left
        out = decode_rgb(full_run.output).astype(np.float64)[:, 8:-8, 8:-8]
        src = decode_rgb(full_mp4.path).astype(np.float64)[:, 11:-11, 12:-12]
        assert np.abs(np.diff(out, axis=0)).mean() < 0.7 * np.abs(np.diff(src, axis=0)).mean()

    def test_plot_is_a_png(self, full_run):
        assert png_size(full_run.plot) == (900, 700)
        image = cv2.imread(full_run.plot)
        assert image is not None and image.shape == (700, 900, 3)
        assert image.std() > 5  # curves and labels, not a blank canvas


class TestTransformsCsv:
    def test_header_and_one_row_per_frame(self, plain_mp4, tmp_path, helpers):
        table = str(tmp_path / "t.csv")
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--transforms", table)
        assert result.code == 0, result.err
        with open(table, newline="") as handle:
            rows = list(csv.reader(handle))
        header, body = rows[0], rows[1:]
        assert header[:3] == ["frame", "pts", "time_s"]
        assert header[3:12] == [f"h{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
        assert header[12:] == ["raw_x", "raw_y", "raw_angle", "smooth_x", "smooth_y", "smooth_angle"]
        assert len(body) == plain_mp4.num_frames
        assert [int(r[0]) for r in body] == list(range(plain_mp4.num_frames))
        assert [int(r[1]) for r in body] == helpers.decoded_pts(plain_mp4.path)
        assert all(len(r) == len(header) and all(math.isfinite(float(v)) for v in r) for r in body)

    def test_no_progress_and_no_output_with_quiet(self, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"))
        assert (result.code, result.out, result.err) == (0, "", "")


class TestFormats:
    @pytest.mark.parametrize("clip", ["odd_mkv", "gray_mkv", "tenbit_clip", "alpha_mov"])
    def test_pixel_formats_work(self, clip, request, tmp_path, helpers):
        source = request.getfixturevalue(clip)
        output = str(tmp_path / "o.mp4")
        result = helpers.run_stabilize(source.path, output)
        assert result.code == 0, result.err
        frames = decode_rgb(output)
        expected = {(96, 72): (66, 88), (97, 73): (66, 88)}[(source.width, source.height)]
        assert frames.shape == (source.num_frames,) + expected + (3,)
        assert frames.astype(np.float64).std() > 10
        # the same instants (Matroska stores ms, the MP4 its own unit)
        src_info, out_info = probe_video(source.path), probe_video(output)
        src_t = [p * src_info.time_base for p in helpers.decoded_pts(source.path)]
        out_t = [p * out_info.time_base for p in helpers.decoded_pts(output)]
        assert [float(t) for t in out_t] == pytest.approx([float(t) for t in src_t], abs=1e-3)

    def test_grey_stays_grey(self, gray_mkv, tmp_path, helpers):
        output = str(tmp_path / "o.mp4")
        assert helpers.run_stabilize(gray_mkv.path, output).code == 0
        frames = decode_rgb(output).astype(np.int32)
        assert np.abs(frames[..., 0] - frames[..., 1]).max() <= 3
        assert np.abs(frames[..., 2] - frames[..., 1]).max() <= 3

    def test_odd_size_without_crop_is_made_even(self, odd_mkv, tmp_path, helpers):
        output = str(tmp_path / "o.mp4")
        result = helpers.run_stabilize(odd_mkv.path, output, "--crop", "0")
        assert result.code == 0, result.err
        assert decode_rgb(output).shape[1:3] == (72, 96)

    @pytest.mark.parametrize("method", ["translation-ewma", "homography-ma", "translation-mvi"])
    def test_other_methods(self, method, plain_mp4, tmp_path, helpers):
        output = str(tmp_path / "o.mkv")
        result = helpers.run_stabilize(plain_mp4.path, output, "--method", method, "--crop", "0.2")
        assert result.code == 0, result.err
        frames = decode_rgb(output)
        assert frames.shape == (plain_mp4.num_frames, 58, 78, 3)  # 96 - 2 * 9 = 78 -> even; 72 - 2 * 7 = 58

    @pytest.mark.parametrize("method", ["translation-ewma", "homography-ma-dual"])
    def test_chained_lag_motion(self, method, plain_mp4, tmp_path, helpers):
        corrections = {}
        for lag_motion in ("direct", "chained"):
            output, table = str(tmp_path / f"{lag_motion}.mp4"), str(tmp_path / f"{lag_motion}.json")
            result = helpers.run_stabilize(plain_mp4.path, output, "--method", method, "--lag-motion", lag_motion,
                                           "--transforms", table)
            assert result.code == 0, result.err
            assert decode_rgb(output).shape[0] == plain_mp4.num_frames
            with open(table) as fh:
                corrections[lag_motion] = np.array([f["correction"] for f in json.load(fh)["frames"]])
        # composed lags are not the network's direct estimates: the plans differ, by little
        difference = np.abs(corrections["direct"] - corrections["chained"])
        assert difference.max() > 1e-4 and difference[:, [2, 5]].max() < 5.0  # translation column, px

    def test_still_camera_lock(self, tmp_path, helpers):
        import math

        import numpy as np

        from stn_stab.data.procedural import render_scene_video
        from stn_stab.data.synthetic_video import make_unsteady_video

        from .conftest import encode_clip

        # a still camera, shaken from frame to frame; and the same with a pan (conftest's plain clip)
        num = 20
        stable = render_scene_video(num, 267, 356, torch.Generator().manual_seed(4), pan_px_per_frame=(0.0, 0.0),
                                    zoom_amplitude=0.0)  # the scene's default gentle zoom is camera motion too
        sign = torch.tensor([(-1.0) ** t for t in range(num)])
        shake = torch.stack([torch.zeros(num), sign * math.radians(0.3), sign * 4.0 / 356, -sign * 3.0 / 267], dim=1)
        frames = make_unsteady_video(stable, shake, crop_ratio=0.1).unstable
        frames = (frames.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()
        still = encode_clip(str(tmp_path / "still.mp4"), np.ascontiguousarray(frames))
        for flag, locked in (("auto", True), ("off", False), ("on", True)):
            result = helpers.run_stabilize(still.path, str(tmp_path / f"{flag}.mp4"), "--still-camera", flag,
                                           quiet=False)
            assert result.code == 0, result.err
            assert ("still camera: view locked" in result.out) == locked, result.out

    def test_still_camera_lock_skips_a_pan(self, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), quiet=False)
        assert result.code == 0 and "view locked" not in result.out, result.out

    def test_keyframe_interval(self, plain_mp4, tmp_path, helpers, monkeypatch):
        pairs = []
        original = MotionEstimator.estimate_pairs

        def counting(self, ref_prepared, cur_prepared):
            pairs.append(ref_prepared.shape[0])
            return original(self, ref_prepared, cur_prepared)

        monkeypatch.setattr(MotionEstimator, "estimate_pairs", counting)
        corrections = {}
        for interval in ("1", "3"):
            pairs.clear()
            output, table = str(tmp_path / f"{interval}.mp4"), str(tmp_path / f"{interval}.json")
            result = helpers.run_stabilize(plain_mp4.path, output, "--keyframe-interval", interval,
                                           "--transforms", table)
            assert result.code == 0, result.err
            assert decode_rgb(output).shape[0] == plain_mp4.num_frames
            assert sum(pairs) == plain_mp4.num_frames - 1   # one pair per frame either way
            with open(table) as fh:
                corrections[interval] = np.array([f["correction"] for f in json.load(fh)["frames"]])
        # against keyframes the pairs are others (frame 3 against frame 0, ...): the plans differ, by little
        difference = np.abs(corrections["1"] - corrections["3"])
        assert difference.max() > 1e-4 and difference[:, [2, 5]].max() < 5.0

    def test_filter_and_level(self, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--method", "similarity-filter",
                                       "--filter", "kalman", "--level", "5")
        assert result.code == 0, result.err


class TestBadInput:
    """Each bad input: exit 2, one line on stderr, no output file, and the input untouched."""

    @pytest.mark.parametrize("clip, fragment", [
        ("garbage_mp4", "not a video file"),
        ("audio_only_m4a", "no video stream (found: 1 audio)"),
        ("zero_frame_mkv", "0 frame(s), at least 2 needed"),
        ("one_frame_mp4", "1 frame(s), at least 2 needed"),
        ("truncated_plain_mp4", "not a video file FFmpeg can open"),
        ("cut_one_frame_mp4", "only 1 decodable frame(s); need at least 2"),
        ("small_mp4", "frames too small (30x24); need at least 32x32"),
    ])
    def test_bad_video(self, clip, fragment, request, tmp_path, helpers):
        source = request.getfixturevalue(clip)
        path = source if isinstance(source, str) else source.path
        output = tmp_path / "o.mp4"
        result = helpers.run_stabilize(path, str(output), "--transforms", str(tmp_path / "t.json"))
        helpers.assert_one_line_error(result, fragment)
        assert sorted(os.listdir(tmp_path)) == []

    def test_video_that_ends_early_is_kept_with_a_warning(self, cut_mp4, tmp_path, helpers):
        # cut at a packet boundary: nothing is damaged, the file just holds fewer frames than its header says
        output = str(tmp_path / "o.mp4")
        result = helpers.run_stabilize(cut_mp4, output)
        assert result.code == 0, result.err
        assert len(result.err_lines) == 1
        assert re.fullmatch(r"stn-stab: warning: .*cut\.mp4: the video ended after (\d+) of the 16 frames "
                            r"its header states \(truncated file\?\)", result.err_lines[0])
        kept = int(re.search(r"after (\d+) of", result.err_lines[0]).group(1))
        assert 2 <= kept < 16
        assert decode_rgb(output).shape[0] == kept
        assert helpers.decoded_pts(output) == helpers.decoded_pts(cut_mp4)

    def test_video_cut_inside_a_packet_is_kept_with_warnings(self, truncated_mp4, tmp_path, helpers):
        # the damaged last packet is skipped (stn_stab.io.decoding): the frames before it are kept, and both the
        # skipped packet and the frames missing at the end are reported
        output = str(tmp_path / "o.mp4")
        result = helpers.run_stabilize(truncated_mp4, output)
        assert result.code == 0, result.err
        assert [line.split(": ", 2)[1] for line in result.err_lines] == ["warning", "warning"]
        assert "1 damaged video packet(s) skipped" in result.err_lines[0]
        assert "the video ended after 9 of the 16 frames its header states" in result.err_lines[1]
        assert decode_rgb(output).shape[0] == 9

    def test_progress_bars_cleared_before_the_error(self, cut_one_frame_mp4, tmp_path, helpers):
        # without --quiet the motion bar was drawn; it is erased (no newline), so one line remains
        result = helpers.run_stabilize(cut_one_frame_mp4, str(tmp_path / "o.mp4"), quiet=False)
        assert result.code == 2
        assert "1/2 motion" in result.err
        lines = result.err.split("\n")
        assert len(lines) == 2 and lines[1] == ""
        assert lines[0].split("\r")[-1].startswith("stn-stab: error: ")

    def test_missing_file(self, tmp_path, helpers):
        result = helpers.run_stabilize(str(tmp_path / "nope.mp4"), str(tmp_path / "o.mp4"))
        helpers.assert_one_line_error(result, "nope.mp4: no such file")
        assert os.listdir(tmp_path) == []

    def test_folder_as_input(self, tmp_path, helpers):
        (tmp_path / "clip.mp4").mkdir()
        result = helpers.run_stabilize(str(tmp_path / "clip.mp4"), str(tmp_path / "o.mp4"))
        helpers.assert_one_line_error(result, "is a folder")

    @pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
    def test_named_pipe(self, tmp_path, helpers):
        # in a process of its own: FFmpeg, were it let open the pipe, would wait for a writer for ever
        pipe = tmp_path / "clip.mp4"
        os.mkfifo(pipe)
        command = [sys.executable, "-m", "stn_stab", "stabilize", str(pipe), "-o", str(tmp_path / "o.mp4")]
        result = subprocess.run(command, env=helpers.subprocess_env(), capture_output=True, text=True, timeout=60)
        assert result.returncode == 2, result.stderr
        assert result.stderr.strip().splitlines() == [f"stn-stab: error: {pipe}: not a regular file (a pipe, socket "
                                                      "or device); the video is read more than once"]
        assert not (tmp_path / "o.mp4").exists()

    def test_text_file(self, tmp_path, helpers):
        text = tmp_path / "notes.mp4"
        text.write_text("not a video\n")
        result = helpers.run_stabilize(str(text), str(tmp_path / "o.mp4"))
        helpers.assert_one_line_error(result, "not a video file")

    def test_unreadable_input(self, plain_mp4, tmp_path, helpers, monkeypatch):
        # running as root defeats chmod, so the OS's answer is simulated
        def denied(path, min_frames=1):
            raise PermissionError(13, "Permission denied", path)

        # the motion pass's decoding probes first (a failure there only means no early start), then the run itself
        monkeypatch.setattr(motion_input, "probe_video", denied)
        monkeypatch.setattr(pipeline_file, "probe_video", denied)
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"))
        helpers.assert_one_line_error(result, "Permission denied")


class TestBadOutput:
    def test_output_is_the_input(self, plain_mp4, helpers):
        result = helpers.run_stabilize(plain_mp4.path, plain_mp4.path)
        helpers.assert_one_line_error(result, "output is the input file itself")

    def test_output_is_a_link_to_the_input(self, plain_mp4, tmp_path, helpers):
        link = tmp_path / "link.mp4"
        link.symlink_to(plain_mp4.path)
        result = helpers.run_stabilize(plain_mp4.path, str(link))
        helpers.assert_one_line_error(result, "output is the input file itself")
        assert os.path.islink(link)

    def test_missing_output_folder(self, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "missing" / "o.mp4"))
        helpers.assert_one_line_error(result, "does not exist")
        assert os.listdir(tmp_path) == []

    def test_output_folder_is_a_file(self, plain_mp4, tmp_path, helpers):
        (tmp_path / "file").write_text("x")
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "file" / "o.mp4"))
        helpers.assert_one_line_error(result, "is not a folder")

    def test_unwritable_output_folder_simulated(self, plain_mp4, tmp_path, helpers, monkeypatch):
        folder = str(tmp_path)
        real_access = os.access
        monkeypatch.setattr(os, "access", lambda p, mode: False if os.path.abspath(p) == folder
                            else real_access(p, mode))
        result = helpers.run_stabilize(plain_mp4.path, os.path.join(folder, "o.mp4"))
        helpers.assert_one_line_error(result, "is not writable")
        assert os.listdir(tmp_path) == []

    @pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc")
    def test_folder_that_refuses_new_files(self, plain_mp4, helpers):
        # /proc passes the writability check (for root) but creates no file: the error names the output, not
        # the temporary file the writer tried to reserve
        result = helpers.run_stabilize(plain_mp4.path, "/proc/o.mp4")
        helpers.assert_one_line_error(result, "/proc/o.mp4: cannot create a file in /proc")
        assert ".tmp-" not in result.err

    @pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can write anywhere")
    def test_unwritable_output_folder(self, plain_mp4, tmp_path, helpers):
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o500)
        try:
            result = helpers.run_stabilize(plain_mp4.path, str(folder / "o.mp4"))
        finally:
            folder.chmod(0o700)
        helpers.assert_one_line_error(result, "is not writable")

    @pytest.mark.parametrize("name", ["o.avi", "o.webm", "o"])
    def test_unsupported_extension(self, name, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / name))
        helpers.assert_one_line_error(result, "unsupported output extension")

    def test_output_is_a_folder(self, plain_mp4, tmp_path, helpers):
        (tmp_path / "o.mp4").mkdir()
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"))
        helpers.assert_one_line_error(result, "is a folder")

    @pytest.mark.parametrize("flag, name, fragment", [
        ("--transforms", "t.txt", "expected one of .json, .csv"),
        ("--plot", "p.jpg", "expected one of .png"),
        ("--transforms", os.path.join("missing", "t.json"), "does not exist"),
        ("--plot", os.path.join("missing", "p.png"), "does not exist"),
    ])
    def test_bad_side_output(self, flag, name, fragment, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), flag, str(tmp_path / name))
        helpers.assert_one_line_error(result, fragment)
        assert os.listdir(tmp_path) == []  # checked before any work: no video either


    def test_side_output_is_the_input(self, plain_mp4, tmp_path, helpers):
        # FFmpeg goes by the content, not the name: a video called .csv still opens
        disguised = tmp_path / "clip.csv"
        disguised.write_bytes(open(plain_mp4.path, "rb").read())
        result = helpers.run_stabilize(str(disguised), str(tmp_path / "o.mp4"), "--transforms", str(disguised))
        helpers.assert_one_line_error(result, "is the input; choose another name")
        assert sorted(os.listdir(tmp_path)) == ["clip.csv"]


class TestAutoFilter:
    @pytest.mark.parametrize("method", ["translation-filter", "homography-filter"])
    def test_chooses_a_table_7_1_filter(self, method, full_mp4, tmp_path, helpers):
        from stn_stab.selection.candidates import table_7_1_candidates

        result = helpers.run_stabilize(full_mp4.path, str(tmp_path / "o.mp4"), "--method", method, "--filter", "auto",
                                       quiet=False)
        assert result.code == 0, result.err
        chosen = re.search(r", filter (\w+) ([0-9.]+) \(auto\)", result.out)
        assert chosen is not None, result.out
        name, level = chosen.groups()
        assert (name, float(level)) in [(c.filter_name, c.level) for c in table_7_1_candidates()]


class TestBadArguments:
    @pytest.mark.parametrize("extra, fragment", [
        (["--crop", "0.95"], "--crop must be in [0, 0.9)"),
        (["--crop", "nan"], "--crop must be in [0, 0.9)"),
        (["--batch-size", "0"], "--batch-size must be >= 1"),
        (["--refine", "-1"], "--refine must be >= 0"),
        (["--keyframe-interval", "0"], "--keyframe-interval must be >= 1"),
        (["--frame-cache-mb", "-1"], "--frame-cache-mb must be >= 0"),
        (["--method", "homography-ma", "--still-camera", "on"], "cannot lock the view"),
        (["--crf", "60"], "--crf must be in [0, 51]"),
        (["--level", "-3"], "--level must be a positive number"),
        (["--device", "nonsense"], "--device nonsense: not a device; use cpu or cuda[:N]"),
        (["--device", "mps"], "use cpu or cuda"),
        (["--method", "translation-ewma", "--filter", "kalman"], "takes no --filter/--level"),
        (["--cutoff-hz", "0"], "--cutoff-hz must be a positive number"),
        (["--method", "similarity-filter", "--filter", "auto"], "--filter auto works with --method"),
        (["--filter", "auto", "--level", "70"], "chooses the level itself"),
    ])
    def test_rejected(self, extra, fragment, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), *extra)
        helpers.assert_one_line_error(result, fragment)
        assert os.listdir(tmp_path) == []

    def test_cutoff_above_nyquist_is_clamped(self, plain_mp4, tmp_path, helpers):
        # the cut-offs are clamped to the frame rate with a warning (issue 21 item 4), not refused
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--filter", "butterworth",
                                       "--level", "2000")
        assert result.code == 0 and "too high for 25 fps" in result.err, result.err

    @pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
    def test_cuda_without_gpu(self, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--device", "cuda")
        helpers.assert_one_line_error(result, "CUDA is not available")

    @pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
    def test_cuda(self, plain_mp4, tmp_path, helpers):
        output = str(tmp_path / "o.mp4")
        result = helpers.run_stabilize(plain_mp4.path, output, "--device", "cuda")
        assert result.code == 0, result.err
        assert decode_rgb(output).shape == (plain_mp4.num_frames, 66, 88, 3)

    def test_missing_weights(self, plain_mp4, tmp_path, helpers):
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--weights",
                                       str(tmp_path / "w.pt"))
        helpers.assert_one_line_error(result, "weights not found")

    def test_garbage_weights(self, plain_mp4, tmp_path, helpers):
        weights = tmp_path / "w.pt"
        weights.write_bytes(b"\x00garbage" * 50)
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--weights", str(weights))
        helpers.assert_one_line_error(result, "cannot load")


class TestExistingOutput:
    def make_existing(self, tmp_path, name="o.mp4", text=b"previous result"):
        path = tmp_path / name
        path.write_bytes(text)
        return str(path)

    def test_replaced_on_success(self, plain_mp4, tmp_path, helpers):
        output = self.make_existing(tmp_path)
        result = helpers.run_stabilize(plain_mp4.path, output, "-y")
        assert result.code == 0, result.err
        assert decode_rgb(output).shape[0] == plain_mp4.num_frames

    def test_untouched_after_bad_input(self, garbage_mp4, tmp_path, helpers):
        output = self.make_existing(tmp_path)
        digest = helpers.sha256(output)
        helpers.assert_one_line_error(helpers.run_stabilize(garbage_mp4, output), "not a video file")
        assert helpers.sha256(output) == digest

    def test_untouched_after_failure_while_rendering(self, plain_mp4, tmp_path, helpers, monkeypatch):
        output = self.make_existing(tmp_path)
        transforms = self.make_existing(tmp_path, "t.json", b"{}")
        digests = helpers.sha256(output), helpers.sha256(transforms)
        real_render = streaming.render_i420  # the CPU render of an even-sized clip: planar YUV
        calls = []

        def render_then_fail(frames, *args):
            calls.append(frames.shape[0])
            if len(calls) == 2:  # the first batch is encoded already
                raise RuntimeError("simulated failure in the second batch")
            return real_render(frames, *args)

        monkeypatch.setattr(streaming, "render_i420", render_then_fail)
        result = helpers.run_stabilize(plain_mp4.path, output, "--transforms", transforms, "-y", *TRANSLATE)
        helpers.assert_one_line_error(result, "RuntimeError: simulated failure in the second batch", code=1)
        assert "internal error" in result.err and "--debug" in result.err
        assert len(calls) == 2
        assert (helpers.sha256(output), helpers.sha256(transforms)) == digests
        assert sorted(os.listdir(tmp_path)) == ["o.mp4", "t.json"]

    def test_untouched_after_interrupt(self, plain_mp4, tmp_path, helpers, monkeypatch):
        output = self.make_existing(tmp_path)
        digest = helpers.sha256(output)

        def interrupt(*args):
            raise KeyboardInterrupt

        monkeypatch.setattr(streaming, "render_i420", interrupt)
        result = helpers.run_stabilize(plain_mp4.path, output, "-y", *TRANSLATE)
        assert result.code == 130
        assert result.err_lines == ["stn-stab: interrupted; no output written"]
        assert helpers.sha256(output) == digest

    def test_untouched_after_sigterm(self, plain_mp4, tmp_path, helpers):
        # a real process, stopped by SIGTERM while it renders: the output is left as it was, no temporary file
        # stays behind (a plain kill would leave the hidden partial file), exit code 143
        import subprocess
        import sys

        output = self.make_existing(tmp_path)
        digest = helpers.sha256(output)
        script = (
            "import os, signal, sys\n"
            "from stn_stab import streaming\n"
            "real = streaming.render_i420\n"
            "def render_then_stop(*args):\n"
            "    os.kill(os.getpid(), signal.SIGTERM)  # as `kill` from outside, while the output file is open\n"
            "    return real(*args)\n"
            "streaming.render_i420 = render_then_stop\n"
            "from stn_stab.__main__ import main\n"
            "sys.exit(main(sys.argv[1:]))\n"
        )
        result = subprocess.run([sys.executable, "-c", script, "stabilize", plain_mp4.path, "-o", output,
                                 "--quiet", "-y", *TRANSLATE], capture_output=True, text=True, timeout=120)
        assert result.returncode == 143, result.stderr
        assert result.stderr.splitlines() == ["stn-stab: SIGTERM received, interrupted; no output written"]
        assert helpers.sha256(output) == digest
        assert os.listdir(tmp_path) == ["o.mp4"]

    def test_debug_shows_the_traceback(self, plain_mp4, tmp_path, helpers, monkeypatch):
        def fail(*args):
            raise RuntimeError("boom")

        monkeypatch.setattr(streaming, "render_i420", fail)
        with pytest.raises(RuntimeError, match="boom"):
            helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--debug", *TRANSLATE)
        assert os.listdir(tmp_path) == []


def decode_planes(path):
    """Reference decoder: (T, H * 3 / 2, W) packed yuv420p planes with plain PyAV."""
    with av.open(path) as container:
        return np.stack([f.to_ndarray(format="yuv420p") for f in container.decode(video=0)])


class TestPlanarRender:
    """Even-sized clips on the CPU are rendered on their YUV planes, without colour conversions."""

    def test_translation_luma_is_an_exact_whole_pixel_copy(self, tmp_path, helpers):
        clip = helpers.encode_clip(str(tmp_path / "shaky.mp4"), helpers.scene_frames(8, seed=2, shaky=True))
        output, transforms = str(tmp_path / "o.mkv"), str(tmp_path / "t.json")
        result = helpers.run_stabilize(clip.path, output, "--transforms", transforms, "--crf", "0", *TRANSLATE)
        assert result.code == 0, result.err
        with open(transforms) as handle:
            shifts = [np.round(np.array(f["correction"]).reshape(3, 3)[:2, 2]).astype(int)
                      for f in json.load(handle)["frames"]]
        assert any(abs(s).max() >= 1 for s in shifts)
        src, out = decode_planes(clip.path)[:, :72], decode_planes(output)[:, :66]  # luma rows
        for t, (dx, dy) in enumerate(shifts):
            # output pixel (y, x) is input pixel (y + 3 - dy, x + 4 - dx): the 4 / 3 px crop after the shift
            expected = np.full((66, 88), 16, np.uint8)
            for y in range(66):
                for x in range(88):
                    sy, sx = y + 3 - dy, x + 4 - dx
                    if 0 <= sy < 72 and 0 <= sx < 96:
                        expected[y, x] = src[t, sy, sx]
            np.testing.assert_array_equal(out[t], expected)  # crf 0: lossless, so bit-exact

    def test_colour_tags_kept(self, tmp_path, helpers):
        path = str(tmp_path / "bt709.mp4")
        with av.open(path, "w") as container:
            stream = container.add_stream("libx264", rate=25, options={"crf": "18"})
            stream.width, stream.height, stream.pix_fmt = 96, 72, "yuv420p"
            ctx = stream.codec_context
            ctx.colorspace, ctx.color_primaries, ctx.color_trc, ctx.color_range = 1, 1, 1, 1  # BT.709, limited
            for i, frame in enumerate(helpers.scene_frames(6, seed=3, shaky=True)):
                video_frame = av.VideoFrame.from_ndarray(frame, format="rgb24").reformat(format="yuv420p")
                video_frame.pts = i
                for packet in stream.encode(video_frame):
                    container.mux(packet)
            for packet in stream.encode(None):
                container.mux(packet)
        output = str(tmp_path / "o.mp4")
        assert helpers.run_stabilize(path, output).code == 0
        assert probe_video(output).color == probe_video(path).color
        assert probe_video(output).color.colorspace == 1


class TestNonFiniteMotion:
    """NaN from the network becomes no motion for that pair, counted in one warning line."""

    def patch_nan(self, monkeypatch, rows):
        real = MotionEstimator.estimate_pairs

        def estimate_with_nan(estimator, ref, cur):
            homo = real(estimator, ref, cur).clone()
            homo[rows(homo.shape[0])] = float("nan")
            return homo

        monkeypatch.setattr(MotionEstimator, "estimate_pairs", estimate_with_nan)

    def test_some_pairs(self, plain_mp4, tmp_path, helpers, monkeypatch):
        # the 10 frames are one motion batch (it reads at least 32): 9 lag-1 pairs in one call, three of them NaN
        self.patch_nan(monkeypatch, lambda n: [0, 4, 8])
        output = str(tmp_path / "o.mp4")
        result = helpers.run_stabilize(plain_mp4.path, output, "--transforms", str(tmp_path / "t.json"))
        assert result.code == 0
        assert result.err_lines == ["stn-stab: warning: 3 of 9 motion estimate(s) were non-finite or degenerate; "
                                    "used no motion (identity) for those frame pairs"]
        assert decode_rgb(output).shape[0] == plain_mp4.num_frames
        with open(tmp_path / "t.json") as handle:
            frames = json.load(handle)["frames"]
        assert all(math.isfinite(v) for f in frames for v in f["correction"])

    def test_all_pairs(self, plain_mp4, tmp_path, helpers, monkeypatch):
        self.patch_nan(monkeypatch, lambda n: slice(None))
        output = str(tmp_path / "o.mp4")
        result = helpers.run_stabilize(plain_mp4.path, output, "--transforms", str(tmp_path / "t.json"))
        assert result.code == 0
        assert len(result.err_lines) == 1 and "9 of 9 motion estimate(s)" in result.err_lines[0]
        with open(tmp_path / "t.json") as handle:
            frames = json.load(handle)["frames"]
        # no motion at all: a still camera path and identity corrections
        assert all(f["raw_x"] == f["raw_y"] == f["raw_angle"] == 0.0 for f in frames)
        assert all(f["correction"] == pytest.approx([1, 0, 0, 0, 1, 0, 0, 0, 1], abs=1e-6) for f in frames)
        # identity correction = the centre crop of the input (up to the H.264 loss)
        out = decode_rgb(output).astype(np.float64)
        src = decode_rgb(plain_mp4.path).astype(np.float64)
        error = np.abs(out - src[:, 3:69, 4:92]).mean()
        assert error < 6.0
        assert np.abs(out - src[:, 3:69, 5:93]).mean() > 2 * error

    @pytest.mark.parametrize("lag_motion, pairs", [("direct", 45), ("chained", 9)])
    def test_lagged_method(self, lag_motion, pairs, plain_mp4, tmp_path, helpers, monkeypatch):
        # homography-ma direct estimates lags 1..20: 0 + 1 + ... + 9 = 45 pairs for 10 frames, all NaN here;
        # chained one pair per frame
        self.patch_nan(monkeypatch, lambda n: slice(None))
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--method", "homography-ma",
                                       "--lag-motion", lag_motion)
        assert result.code == 0
        assert len(result.err_lines) == 1 and f"{pairs} of {pairs} motion estimate(s)" in result.err_lines[0]


class TestHelpers:
    def test_strictly_increasing(self):
        assert pipeline_file.strictly_increasing([0, 5, 5, 3, 9]) == ([0, 5, 6, 7, 9], 2)
        assert pipeline_file.strictly_increasing([0, 1, 2]) == ([0, 1, 2], 0)

    def test_the_estimator_runs_with_folded_batch_norms(self, plain_mp4, tmp_path):
        # inference only: the CLI folds the BatchNorms into the convolutions (fold_batch_norms), ~10 % of the
        # motion pass
        from stn_stab.pipeline.options import StabilizeOptions

        estimator = pipeline_file._load_estimator(StabilizeOptions())
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in estimator.modules())
        assert not estimator.localization.training

    def test_repeated_timestamps_are_fixed(self, plain_mp4, tmp_path, helpers, monkeypatch):
        from stn_stab.io.decoding import FrameDecoder

        real_pts = FrameDecoder._frame_pts

        def repeating(decoder, frame, previous, index):
            # every frame stamped as the first, in both passes (as a file with repeated stamps decodes)
            return previous if previous is not None else real_pts(decoder, frame, previous, index)

        monkeypatch.setattr(FrameDecoder, "_frame_pts", repeating)
        output = str(tmp_path / "o.mp4")
        result = helpers.run_stabilize(plain_mp4.path, output)
        assert result.code == 0
        # the 10 frames, all stamped as the first: 9 repeats
        assert result.err_lines == ["stn-stab: warning: 9 repeated or decreasing timestamp(s) moved forward by "
                                    "one tick"]
        pts = helpers.decoded_pts(output)
        assert len(pts) == plain_mp4.num_frames and pts == sorted(set(pts))


class TestMotionInputHandOver:
    """``stabilize_file`` uses the motion pass's frames decoded ahead only when they are the right ones."""

    @staticmethod
    def parsed(*argv: str):
        """``(input, output, options)`` of a command line."""
        import argparse

        from stn_stab.cli.stabilize import add_arguments, options_from_args

        parser = argparse.ArgumentParser()
        add_arguments(parser)
        args = parser.parse_args([*argv, "--quiet"])
        return args.input[0], args.output, options_from_args(args)

    @staticmethod
    def ended(ahead) -> bool:
        # the decoding thread, or the decoding process, is over
        return ahead.process.pid == 0 if hasattr(ahead, "process") else not ahead.frames._thread.is_alive()

    @pytest.mark.parametrize("in_process", [False, True])
    def test_matching_frames_are_used(self, plain_mp4, tmp_path, in_process):
        from stn_stab.io.decode_process import fork_available
        from stn_stab.motion_input import MotionInput

        if in_process and not fork_available():
            pytest.skip("needs os.fork (Linux)")
        ahead = MotionInput.start(plain_mp4.path, in_process=in_process)
        summary = pipeline_file.run_stabilize(*self.parsed(plain_mp4.path, "-o", str(tmp_path / "o.mp4")), ahead)
        assert summary.frames == 10
        assert ahead.decoded_all and self.ended(ahead)
        if not in_process:
            assert ahead.frames._buffer.empty()  # all taken by the motion pass

    @pytest.mark.parametrize("in_process", [False, True])
    def test_another_files_frames_are_replaced(self, plain_mp4, full_mp4, tmp_path, helpers, in_process):
        from stn_stab.io.decode_process import fork_available
        from stn_stab.motion_input import MotionInput

        if in_process and not fork_available():
            pytest.skip("needs os.fork (Linux)")
        other = MotionInput.start(full_mp4.path, in_process=in_process)
        output = str(tmp_path / "o.mp4")
        summary = pipeline_file.run_stabilize(*self.parsed(plain_mp4.path, "-o", output), other)
        assert summary.frames == 10 and len(helpers.decoded_pts(output)) == 10
        assert self.ended(other)  # closed, not left running

    @pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
    def test_the_process_and_the_thread_give_the_same_video(self, full_mp4, tmp_path):
        from stn_stab.motion_input import MotionInput

        outputs = []
        for in_process in (False, True):
            output = str(tmp_path / f"o_{in_process}.mp4")
            ahead = MotionInput.start(full_mp4.path, cache_bytes=2 ** 26, in_process=in_process)
            # whole-pixel shifts, encoded losslessly: x264's frame threads cannot make the two files differ
            args = self.parsed(full_mp4.path, "-o", output, "--method", "translation-filter", "--crf", "0")
            summary = pipeline_file.run_stabilize(*args, ahead)
            assert summary.frames_reused > 0  # the kept frames were rendered, not decoded again
            with av.open(output) as container:
                outputs.append(np.stack([frame.to_ndarray() for frame in container.decode(video=0)]))
        assert outputs[0].shape == outputs[1].shape and np.array_equal(outputs[0], outputs[1])

    def test_the_render_pass_reuses_the_frames_kept(self, full_mp4, tmp_path, monkeypatch):
        import av
        import numpy as np

        import stn_stab.io.decoding as decoding
        from stn_stab.io.frame_cache import frame_bytes

        with av.open(full_mp4.path) as container:
            one = frame_bytes(next(container.decode(video=0)))
        opened = []
        real_open = decoding.open_input
        monkeypatch.setattr(decoding, "open_input", lambda path: opened.append(path) or real_open(path))
        outputs = {}
        # budget -> (frames reused, decoders opened): the whole video; its last 5 frames; nothing
        for budget, reused, opens in (("512", 12, 1), ("5 frames", 5, 2), ("0", 0, 2)):
            opened.clear()
            outputs[budget] = str(tmp_path / f"cache_{budget.split()[0]}.mp4")
            megabytes = "0" if budget == "0" else "512"
            if budget == "5 frames":  # below a megabyte at this size
                monkeypatch.setattr(pipeline_file, "frame_cache_bytes", lambda args: 5 * one)
            summary = pipeline_file.run_stabilize(*self.parsed(full_mp4.path, "-o", outputs[budget], "--crf", "0",
                                                                "--frame-cache-mb", megabytes))
            monkeypatch.undo()
            monkeypatch.setattr(decoding, "open_input", lambda path: opened.append(path) or real_open(path))
            assert summary.frames_reused == reused
            assert opened.count(full_mp4.path) == opens  # the passes' decoders
        # the same frames rendered every way (lossless: lossy x264 output differs a little from run to run)
        decoded = {}
        for budget, path in outputs.items():
            with av.open(path) as container:
                decoded[budget] = np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
        assert decoded["0"].shape[0] == len(full_mp4.pts)
        for budget in ("512", "5 frames"):
            assert np.array_equal(decoded[budget], decoded["0"])

    def test_the_gil_switch_interval_is_restored(self, plain_mp4, tmp_path, helpers):
        import sys

        before = sys.getswitchinterval()
        assert helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4")).code == 0
        assert sys.getswitchinterval() == before

    def test_bad_arguments_fail_before_any_decoding(self, plain_mp4, tmp_path, helpers, monkeypatch):
        from stn_stab.motion_input import MotionInput

        started = []
        monkeypatch.setattr(MotionInput, "start", classmethod(lambda cls, path, cache_bytes=0: started.append(path)))
        result = helpers.run_stabilize(plain_mp4.path, str(tmp_path / "o.mp4"), "--crop", "0.95")
        helpers.assert_one_line_error(result, "--crop must be in [0, 0.9)")
        assert started == []
