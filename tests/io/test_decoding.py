"""FrameDecoder: torch-free frames and timestamps, the same as VideoReader's."""

import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest
import torch

from stn_stab.io.decoding import (
    MAX_DAMAGED_BEFORE_FIRST_FRAME,
    Alignment,
    DecoderConfig,
    FrameDecoder,
    VideoDamageWarning,
    align_to_pts,
)
from stn_stab.io.errors import CorruptVideoError
from stn_stab.io.probe import probe_video
from stn_stab.io.video import VideoReader


class TestFrameDecoder:
    @pytest.mark.parametrize("pixel_format, shape", [("rgb24", (48, 64, 3)), ("gray", (48, 64)),
                                                     ("luma", (48, 64)), ("yuv420p", (72, 64))])
    def test_shapes_and_pts(self, square_mp4, pixel_format, shape):
        decoded = list(FrameDecoder(square_mp4.path, pixel_format))
        assert len(decoded) == 30
        assert all(image.shape == shape and image.dtype == np.uint8 for image, _ in decoded)
        stamps = [stamp for _, stamp in decoded]
        assert stamps == [s for b in VideoReader(square_mp4.path, batch_size=8) for s in b.pts]
        assert len(set(np.diff(stamps))) == 1 and stamps[1] > stamps[0]  # constant frame rate

    @pytest.mark.parametrize("pixel_format, shrink, shape", [("rgb24", 1, (48, 64, 3)), ("luma", 2, (24, 32)),
                                                             ("gray", 3, (16, 21)), ("yuv420p", 1, (72, 64))])
    def test_image_shape(self, square_mp4, pixel_format, shrink, shape):
        decoder = FrameDecoder(square_mp4.path, pixel_format, shrink)
        assert decoder.image_shape == shape == next(iter(decoder))[0].shape

    def test_equals_the_reader(self, square_mp4):
        decoder = FrameDecoder(square_mp4.path, "luma", shrink=2)
        mine = torch.stack([torch.from_numpy(np.array(image)) for image, _ in decoder])
        read = torch.cat([b.frames for b in VideoReader(square_mp4.path, batch_size=7, dtype=torch.uint8,
                                                        pixel_format="luma", shrink=2)])
        assert torch.equal(mine, read[:, 0])

    def test_reader_batches_a_running_decoder(self, square_mp4):
        reader = VideoReader(square_mp4.path, batch_size=8, pixel_format="luma", dtype=torch.uint8)
        batches = list(reader.batches_from(iter(reader.decoder)))
        assert [b.frames.shape[0] for b in batches] == [8, 8, 8, 6] and [b.index for b in batches] == [0, 8, 16, 24]
        assert torch.equal(torch.cat([b.frames for b in batches]), torch.cat([b.frames for b in reader]))

    def test_max_frames_and_config(self, square_mp4):
        decoder = FrameDecoder(square_mp4.path, "gray", shrink=3, decode_threads=1, max_frames=5)
        assert decoder.config == DecoderConfig(square_mp4.path, "gray", 3, 1, 5)
        assert decoder.output_size == (21, 16) and len(list(decoder)) == 5

    def test_errors(self, square_mp4, tmp_path):
        with pytest.raises(ValueError, match="pixel_format"):
            FrameDecoder(square_mp4.path, "bgr24")
        with pytest.raises(ValueError, match="shrink"):
            FrameDecoder(square_mp4.path, "rgb24", shrink=2)
        with pytest.raises(TypeError, match="decode_threads"):
            FrameDecoder(square_mp4.path, decode_threads=1.0)
        with pytest.raises(ValueError, match="max_frames"):
            FrameDecoder(square_mp4.path, max_frames=0)
        with pytest.raises(FileNotFoundError):
            FrameDecoder(str(tmp_path / "missing.mp4"))

    def test_needs_no_torch(self):
        # the CLI starts this decoder before torch has loaded
        code = ("import sys; import stn_stab.io.decoding, stn_stab.io.prefetch, stn_stab.io.probe; "
                "sys.exit('torch' in sys.modules)")
        assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def _demuxed(path: str, kind: str):
    import av

    with av.open(path) as container:
        stream = container.streams.video[0] if kind == "video" else container.streams.audio[0]
        return [(p.pos, p.size, p.pts) for p in container.demux(stream) if p.size > 0]


def _decoding(path: str, **kwargs):
    """(pts list, warnings' texts, report) of a whole decoding, warnings recorded."""
    import warnings

    decoder = FrameDecoder(path, "gray", **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        stamps = [stamp for _, stamp in decoder]
    return stamps, [str(w.message) for w in caught if issubclass(w.category, VideoDamageWarning)], \
        decoder.last_report


class TestEndOfVideoCheck:
    """A video that ends before its header's frame count or its stated duration is reported, in every container."""

    @pytest.fixture(scope="class")
    def mkv_with_audio(self, tmp_path_factory, helpers):
        path = str(tmp_path_factory.mktemp("end") / "av.mkv")
        audio = dict(codec="aac", rate=44100, layout="stereo", seconds=1.0)
        return helpers.encode_video(path, helpers.moving_square(30), audio=audio)

    def _broken_block(self, clip, tmp_path) -> str:
        # flip the SimpleBlock ID (0xA3) of an audio block early in the cluster: the demuxer loses the rest of
        # the cluster, video included, and just ends there (no error), as ffmpeg does
        data = bytearray(open(clip.path, "rb").read())
        pos = _demuxed(clip.path, "audio")[4][0]
        assert data[pos - 3] == 0xA3
        data[pos - 3] ^= 0xFF
        path = str(tmp_path / "broken_block.mkv")
        open(path, "wb").write(bytes(data))
        return path

    def test_matroska_truncation_is_a_warning(self, mkv_with_audio, tmp_path):
        path = self._broken_block(mkv_with_audio, tmp_path)
        stamps, texts, report = _decoding(path)
        assert 0 < len(stamps) < 10
        assert report.expected_from == "duration" and report.expected_frames == 30
        assert report.frames == len(stamps) and report.missing_frames == 30 - len(stamps) and report.damaged
        assert texts == [f"{path}: the video ended after {len(stamps)} of the ~30 frames its duration states "
                         "(truncated or damaged file?)"]

    def test_matroska_truncation_is_an_error_under_strict(self, mkv_with_audio, tmp_path):
        path = self._broken_block(mkv_with_audio, tmp_path)
        with pytest.raises(CorruptVideoError, match=r"ended after \d of the ~30 frames .* \(strict\)"):
            _decoding(path, strict=True)

    def test_whole_files_give_no_warning(self, mkv_with_audio, square_mkv, vfr_mp4, tmp_path, helpers):
        encode_video = helpers.encode_video
        clips = [mkv_with_audio.path, square_mkv.path, vfr_mp4.path]
        # audio longer than the video: the container's duration is not the video's
        longer = dict(codec="aac", rate=44100, layout="stereo", seconds=2.0)
        for ext in ("ts", "flv", "nut", "mkv"):
            clips.append(encode_video(str(tmp_path / f"long_audio.{ext}"), helpers.moving_square(30),
                                      audio=longer).path)
        clips.append(encode_video(str(tmp_path / "vfr.mkv"), helpers.moving_square(len(helpers.vfr_pts)),
                                  pts=helpers.vfr_pts, time_base=Fraction(1, 12800)).path)
        for path in clips:
            stamps, texts, report = _decoding(path)
            assert texts == [] and not report.damaged, path
            assert report.complete and report.frames == len(stamps)

    def test_cut_matroska_without_audio(self, square_mkv, tmp_path):
        # the container's duration is the video's where the video is its only stream; the Cues and Tags at
        # the end are lost too, so this checks the duration written in the header (Segment Info)
        data = open(square_mkv.path, "rb").read()
        video = _demuxed(square_mkv.path, "video")
        path = str(tmp_path / "cut.mkv")
        open(path, "wb").write(data[: video[12][0] + video[12][1]])
        stamps, texts, report = _decoding(path)
        assert len(stamps) < 30 and report.expected_frames == 30 and len(texts) == 1

    def test_header_count(self, noise_faststart_mp4, tmp_path):
        video = _demuxed(noise_faststart_mp4.path, "video")
        path = str(tmp_path / "cut.mp4")
        open(path, "wb").write(open(noise_faststart_mp4.path, "rb").read()[: video[20][0] + video[20][1]])
        stamps, texts, report = _decoding(path)
        assert len(stamps) == 21 and report.expected_from == "header" and report.expected_frames == 40
        assert texts == [f"{path}: the video ended after 21 of the 40 frames its header states (truncated file?)"]

    def test_max_frames_is_not_a_shortfall(self, square_mkv):
        stamps, texts, report = _decoding(square_mkv.path, max_frames=5)
        assert len(stamps) == 5 and texts == [] and not report.complete and report.expected_frames is None


class TestDamagedPackets:
    """A damaged packet is skipped (its frame dropped, the others' timestamps kept) and counted."""

    def _garbled(self, clip, tmp_path, indices, name="garbled.mp4") -> str:
        data = bytearray(open(clip.path, "rb").read())
        rng = np.random.default_rng(0)
        for index in indices:
            pos, size, _ = _demuxed(clip.path, "video")[index]
            data[pos:pos + size] = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        path = str(tmp_path / name)
        open(path, "wb").write(bytes(data))
        return path

    def test_one_damaged_packet_is_skipped(self, noise_faststart_mp4, tmp_path):
        path = self._garbled(noise_faststart_mp4, tmp_path, [15])
        whole = [stamp for _, stamp in FrameDecoder(noise_faststart_mp4.path, "gray")]
        stamps, texts, report = _decoding(path)
        assert report.skipped_packets == 1 and report.frames == len(stamps) == 39
        assert set(stamps) < set(whole) and stamps == sorted(stamps)  # the others keep their timestamps
        assert texts == [f"{path}: 1 damaged video packet(s) skipped; their frames are missing from the output "
                         "(the other frames keep their timestamps)"]

    def test_reader_reports_too(self, noise_faststart_mp4, tmp_path):
        path = self._garbled(noise_faststart_mp4, tmp_path, [15])
        reader = VideoReader(path, batch_size=8)
        with pytest.warns(VideoDamageWarning, match="1 damaged video packet"):
            assert sum(b.frames.shape[0] for b in reader) == 39
        assert reader.last_report.skipped_packets == 1

    def test_strict_raises_at_the_damage(self, noise_faststart_mp4, tmp_path):
        path = self._garbled(noise_faststart_mp4, tmp_path, [15])
        seen = 0
        with pytest.raises(CorruptVideoError, match=r"garbled.mp4: corrupt video data after frame \d+ .*\(strict\)"):
            for _ in FrameDecoder(path, "gray", strict=True):
                seen += 1
        assert 0 < seen < 20

    def test_nothing_decodes_fails_fast(self, long_mp4, tmp_path):
        info = probe_video(long_mp4.path)  # the damaged file's own probe would refuse it already
        path = self._garbled(long_mp4, tmp_path, range(60), name="all.mp4")
        decoder = FrameDecoder(path, "gray", info=info)
        with pytest.raises(CorruptVideoError, match="no frame decodes"):
            list(decoder)
        assert decoder.last_report.skipped_packets == MAX_DAMAGED_BEFORE_FIRST_FRAME < 60
        with pytest.raises(CorruptVideoError, match="no frame decodes"):
            probe_video(path)

    def test_probe_skips_damage_before_the_first_frame(self, tmp_path, helpers):
        # the first key frame garbled: the probe (and the decoder) start at the next key frame (frame 10)
        clip = helpers.encode_video(str(tmp_path / "gop10.mp4"), helpers.noise_frames(30, seed=5),
                                    options={"g": "10"})
        path = self._garbled(clip, tmp_path, [0, 1, 2])
        info = probe_video(path)
        stamps, texts, report = _decoding(path)
        assert info.num_frames == 30 and info.damaged_packets >= 1
        # from the next key frame on (a B-frame before it may decode too), all frames, as they were
        whole = [stamp for _, stamp in FrameDecoder(clip.path, "gray")]
        assert report.skipped_packets == 3 and 20 <= len(stamps) < 27 and stamps == whole[-len(stamps):]
        assert len(texts) == 2  # the skipped packets, and the frames they cost


class TestAlignToPts:
    """A second pass over a damaged file yields exactly the first pass's timestamps."""

    def _frames(self, stamps):
        return [(np.full((2, 2), s % 256, np.uint8), s) for s in stamps]

    def _aligned(self, got, expected):
        import warnings

        alignment = Alignment()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = list(align_to_pts(self._frames(got), expected, alignment, "x.mp4"))
        return out, alignment, [str(w.message) for w in caught]

    def test_unchanged(self):
        out, alignment, texts = self._aligned([0, 1, 2, 3], [0, 1, 2, 3])
        assert [s for _, s in out] == [0, 1, 2, 3] and texts == [] and alignment.repeated == alignment.dropped == 0

    def test_missing_frames_repeat_the_previous(self):
        out, alignment, texts = self._aligned([0, 1, 4, 5], [0, 1, 2, 3, 4, 5])
        assert [s for _, s in out] == [0, 1, 2, 3, 4, 5]
        assert [int(image[0, 0]) for image, _ in out] == [0, 1, 1, 1, 4, 5]
        assert alignment.repeated == 2 and texts == ["x.mp4: this pass decoded other frames than the first "
                                                     "(2 repeated, 0 dropped to match it; damaged file)"]

    def test_extra_frames_dropped(self):
        out, alignment, _ = self._aligned([0, 1, 7, 2, 3], [0, 1, 2, 3])
        assert [s for _, s in out] == [0, 1, 2, 3] and alignment.dropped == 1

    def test_missing_at_the_start_and_end(self):
        out, alignment, _ = self._aligned([2, 3], [0, 1, 2, 3, 4])
        assert [s for _, s in out] == [0, 1, 2, 3, 4]
        assert [int(image[0, 0]) for image, _ in out] == [2, 2, 2, 3, 3] and alignment.repeated == 3

    def test_repeated_stamps_in_the_file(self):
        out, _, texts = self._aligned([0, 5, 5, 9], [0, 5, 5, 9])
        assert [s for _, s in out] == [0, 5, 5, 9] and texts == []

    def test_nothing_decoded(self):
        with pytest.raises(CorruptVideoError, match="no frame decoded"):
            list(align_to_pts(iter([]), [0, 1], path="x.mp4"))

    def test_threaded_and_single_threaded_passes_of_a_damaged_file(self, tmp_path, helpers):
        # frame-threaded decoding conceals damage differently from single-threaded decoding: find such a file
        # (seeded), then check that the aligned second pass gives the first pass's timestamps
        import random
        import warnings

        clip = helpers.encode_video(str(tmp_path / "n.mp4"), helpers.noise_frames(40, seed=3), options={"g": "8"})
        data = open(clip.path, "rb").read()
        packets = _demuxed(clip.path, "video")
        rng = random.Random(0)
        path = str(tmp_path / "damaged.mp4")
        for _ in range(40):
            damaged = bytearray(data)
            for _ in range(rng.randint(1, 3)):
                pos, size, _ = packets[rng.randrange(1, len(packets))]
                count = rng.randint(1, size)
                damaged[pos:pos + count] = bytes(rng.randrange(256) for _ in range(count))
            open(path, "wb").write(bytes(damaged))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    info = probe_video(path)
                    first = [stamp for _, stamp in FrameDecoder(path, "luma", decode_threads=1, info=info)]
                    second = FrameDecoder(path, "yuv420p", info=info)
                    plain = [stamp for _, stamp in second]
                except CorruptVideoError:
                    continue
                if plain != first:
                    aligned = [stamp for _, stamp in align_to_pts(iter(second), first, path=path)]
                    assert aligned == first
                    return
        pytest.skip("no seed gave different frames in the two passes with this FFmpeg build and core count")
