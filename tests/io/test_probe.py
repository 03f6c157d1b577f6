import os
from fractions import Fraction

import av
import pytest

from stn_stab.io.errors import (
    CorruptVideoError,
    NotAVideoError,
    NoVideoStreamError,
    TooFewFramesError,
    VideoError,
    VideoNotFoundError,
)
from stn_stab.io.probe import normalise_rotation, probe_video, require_frames


def count_decoded_frames(path: str) -> int:
    with av.open(path) as container:
        return sum(1 for _ in container.decode(video=0))


class TestProbeVideo:
    def test_mp4_facts(self, square_mp4):
        info = probe_video(square_mp4.path)
        assert (info.width, info.height) == (64, 48)
        assert info.num_frames == 30 == count_decoded_frames(square_mp4.path)
        assert info.frame_count_source == "container"
        assert info.fps_fraction == Fraction(25) and info.fps == 25.0
        assert info.codec == "h264" and info.pix_fmt == "yuv420p"
        assert info.bit_depth == 8 and not info.has_alpha
        assert info.rotation == 0 and info.display_size == (64, 48)
        assert info.audio is None and not info.has_audio
        assert info.duration == pytest.approx(30 / 25, abs=1e-6)
        assert info.path == square_mp4.path
        with av.open(square_mp4.path) as container:
            assert info.time_base == container.streams.video[0].time_base

    def test_frame_count_by_demuxing(self, square_mkv):
        info = probe_video(square_mkv.path)
        assert info.frame_count_source == "demux"
        assert info.num_frames == 30 == count_decoded_frames(square_mkv.path)
        assert info.fps == pytest.approx(25.0)

    def test_audio_stream(self, audio_mp4):
        info = probe_video(audio_mp4.path)
        assert info.has_audio
        assert info.audio.codec == "aac"
        assert info.audio.sample_rate == 44100 and info.audio.channels == 2
        assert info.audio.duration == pytest.approx(1.0, abs=0.05)
        assert info.audio.stream_index != info.stream_index

    def test_ten_bit(self, tenbit_clip):
        info = probe_video(tenbit_clip.path)
        assert info.bit_depth == 10 and info.pix_fmt == "yuv420p10le"

    def test_alpha(self, alpha_mov):
        info = probe_video(alpha_mov.path)
        assert info.has_alpha and info.pix_fmt == "rgba" and info.codec == "png"

    def test_gray(self, gray_mkv):
        info = probe_video(gray_mkv.path)
        assert info.pix_fmt == "gray" and not info.has_alpha and info.num_frames == 5

    def test_odd_size(self, odd_size_mkv):
        info = probe_video(odd_size_mkv.path)
        assert (info.width, info.height) == (65, 49)

    @pytest.mark.parametrize("fixture, expected", [("rotated_mp4", 90), ("rotated_minus90_mp4", -90)])
    def test_rotation(self, request, helpers, fixture, expected):
        clip = request.getfixturevalue(fixture)
        info = probe_video(clip.path)
        assert info.rotation == expected
        assert info.rotation == pytest.approx(helpers.ffmpeg_reported_rotation(clip.path))
        assert (info.width, info.height) == (64, 48)  # stored size, before rotation
        assert info.display_size == (48, 64)

    def test_vfr_rate_is_average(self, vfr_mp4):
        info = probe_video(vfr_mp4.path)
        assert info.num_frames == len(vfr_mp4.pts)
        assert info.time_base == Fraction(1, 12800)
        span = (vfr_mp4.pts[-1] - vfr_mp4.pts[0]) / 12800
        assert 0.5 * (len(vfr_mp4.pts) - 1) / span < info.fps < 2 * len(vfr_mp4.pts) / span

    def test_missing_file(self, tmp_path):
        path = str(tmp_path / "missing.mp4")
        with pytest.raises(VideoNotFoundError, match="missing.mp4: no such file") as caught:
            probe_video(path)
        assert isinstance(caught.value, FileNotFoundError) and isinstance(caught.value, VideoError)

    def test_garbage_file(self, garbage_mp4):
        with pytest.raises(NotAVideoError, match="garbage.mp4: not a video file") as caught:
            probe_video(garbage_mp4)
        assert isinstance(caught.value, ValueError)

    def test_folder(self, tmp_path):
        with pytest.raises(NotAVideoError, match="is a folder"):
            probe_video(str(tmp_path))

    @pytest.mark.skipif(not os.path.exists("/dev/null"), reason="needs /dev/null")
    def test_device(self):
        with pytest.raises(NotAVideoError, match="/dev/null: not a regular file"):
            probe_video("/dev/null")

    def test_audio_only(self, audio_only_m4a):
        with pytest.raises(NoVideoStreamError) as caught:
            probe_video(audio_only_m4a)
        assert str(caught.value) == f"{audio_only_m4a}: no video stream (found: 1 audio)"
        assert "\n" not in str(caught.value)

    def test_too_few_frames(self, one_frame_mp4):
        assert probe_video(one_frame_mp4.path).num_frames == 1
        with pytest.raises(TooFewFramesError, match=r"1 frame\(s\), at least 2 needed"):
            probe_video(one_frame_mp4.path, min_frames=2)

    def test_corrupt_file_probes_but_declares_frames(self, corrupt_mp4):
        # The index (moov) is intact, so probing succeeds; reading fails later (see test_video.py).
        info = probe_video(corrupt_mp4.path)
        assert info.num_frames == 40

    def test_corrupt_first_frame(self, tmp_path, square_mp4):
        data = bytearray(open(square_mp4.path, "rb").read())
        with av.open(square_mp4.path) as container:
            first = next(container.demux(video=0))
            offset, size = first.pos, first.size
        data[offset : offset + size] = bytes(size)  # zero the first (key) frame
        path = str(tmp_path / "zeroed.mp4")
        open(path, "wb").write(bytes(data))
        with pytest.raises(CorruptVideoError, match="zeroed.mp4: corrupt video data while probing"):
            probe_video(path)

    def test_argument_errors(self, square_mp4):
        with pytest.raises(TypeError):
            probe_video(square_mp4.path, min_frames=1.5)
        with pytest.raises(ValueError):
            probe_video(square_mp4.path, min_frames=-1)

    def test_accepts_pathlike(self, square_mp4):
        from pathlib import Path

        assert probe_video(Path(square_mp4.path)).path == os.fspath(square_mp4.path)


class TestRequireFrames:
    def test_enough_frames_give_the_info_back(self, square_mp4):
        info = probe_video(square_mp4.path, min_frames=0)
        assert require_frames(info, 30) is info

    def test_too_few_frames_as_probe_video_says(self, one_frame_mp4):
        info = probe_video(one_frame_mp4.path, min_frames=0)
        with pytest.raises(TooFewFramesError) as caught:
            require_frames(info, 2)
        with pytest.raises(TooFewFramesError) as probed:
            probe_video(one_frame_mp4.path, min_frames=2)
        assert str(caught.value) == str(probed.value)


class TestNormaliseRotation:
    @pytest.mark.parametrize(
        "degrees, expected",
        [(0, 0), (90, 90), (-90, -90), (180, 180), (-180, 180), (270, -90), (-270, 90), (360, 0), (89.6, 90)],
    )
    def test_values(self, degrees, expected):
        assert normalise_rotation(degrees) == expected


def _mp4_with_title(path: str, title: str) -> str:
    """A 5-frame MP4 whose container title tag is ``title`` (ASCII, to be patched afterwards)."""
    import numpy as np

    with av.open(path, "w") as out:
        out.metadata["title"] = title
        stream = out.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for t in range(5):
            image = np.full((48, 64, 3), 40 + 20 * t, np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    return path


class TestLenientMetadata:
    """Tags that are not UTF-8 do not make a playable file unreadable (ffmpeg plays these)."""

    def test_latin1_title(self, tmp_path):
        from stn_stab.io.decoding import FrameDecoder

        path = _mp4_with_title(str(tmp_path / "latin1.mp4"), "Zzzzzzz")
        data = open(path, "rb").read()
        assert data.count(b"Zzzzzzz") == 1
        patched = data.replace(b"Zzzzzzz", "Caf\xe9 zz".encode("latin-1"))  # same length, not UTF-8
        open(path, "wb").write(patched)
        with pytest.raises(UnicodeDecodeError):  # what PyAV does by default: the case this guards against
            av.open(path).close()
        info = probe_video(path)
        assert info.num_frames == 5
        assert sum(1 for _ in FrameDecoder(path, info=info)) == 5

    def test_flipped_byte_in_compatible_brands(self, tmp_path, square_mp4):
        data = bytearray(open(square_mp4.path, "rb").read())
        assert data[4:8] == b"ftyp" and len(data) > 20
        data[17] ^= 0x80  # inside the first compatible brand (offset 16..19): not ASCII any more
        path = str(tmp_path / "ftyp.mp4")
        open(path, "wb").write(bytes(data))
        with pytest.raises(UnicodeDecodeError):
            av.open(path).close()
        info = probe_video(path)
        assert info.num_frames == 30
        assert count_decoded_frames_leniently(path) == 30


def count_decoded_frames_leniently(path: str) -> int:
    with av.open(path, metadata_errors="replace") as container:
        return sum(1 for _ in container.decode(video=0))
