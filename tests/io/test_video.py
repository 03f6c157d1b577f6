import errno
import gc
import hashlib
import os
import subprocess
import sys
import weakref
from fractions import Fraction

import av
import numpy as np
import pytest
import torch

from stn_stab.io.errors import CorruptVideoError, NotAVideoError, OutputPathError, OutputWriteError, VideoNotFoundError
from stn_stab.io.probe import normalise_rotation, probe_video
from stn_stab.io.video import FrameBatch, VideoReader, VideoWriter


def reference_decode(path: str):
    """Reference reader written with plain PyAV: (T, H, W, 3) uint8 frames and their pts."""
    with av.open(path) as container:
        frames = [(f.to_ndarray(format="rgb24"), f.pts) for f in container.decode(video=0)]
    return np.stack([f for f, _ in frames]), [p for _, p in frames]


def read_all(path: str, **kwargs):
    batches = list(VideoReader(path, **kwargs))
    return torch.cat([b.frames for b in batches]), [p for b in batches for p in b.pts], batches


def to_uint8_hwc(frames: torch.Tensor) -> np.ndarray:
    return (frames * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()


def sha256(path: str) -> str:
    with open(path, "rb") as handle:
        return hashlib.sha256(handle.read()).hexdigest()


def audio_packets(path: str):
    """(pts in seconds, duration in seconds, payload bytes) of every audio packet, in file order."""
    with av.open(path) as container:
        stream = container.streams.audio[0]
        return [
            (float(p.pts * p.time_base), float(p.duration * p.time_base), bytes(p))
            for p in container.demux(stream)
            if p.size > 0
        ]


def frame_times(path: str):
    """Presentation times in seconds of the decoded frames."""
    with av.open(path) as container:
        return [float(f.pts * f.time_base) for f in container.decode(video=0)]


class TestVideoReader:
    def test_batches_shapes_and_range(self, square_mp4):
        batches = list(VideoReader(square_mp4.path, batch_size=8))
        assert all(isinstance(b, FrameBatch) for b in batches)
        assert [b.frames.shape[0] for b in batches] == [8, 8, 8, 6]
        assert [b.index for b in batches] == [0, 8, 16, 24]
        for batch in batches:
            assert batch.frames.shape[1:] == (3, 48, 64)
            assert batch.frames.dtype == torch.float32 and batch.frames.is_contiguous()
            assert 0.0 <= batch.frames.min() and batch.frames.max() <= 1.0
            assert len(batch.pts) == batch.frames.shape[0]
            assert all(isinstance(p, int) for p in batch.pts)

    def test_matches_reference_decoder(self, square_mp4):
        frames, pts, _ = read_all(square_mp4.path, batch_size=7)
        expected, expected_pts = reference_decode(square_mp4.path)
        np.testing.assert_array_equal(to_uint8_hwc(frames), expected)
        assert pts == expected_pts == [i * 512 for i in range(30)]  # 25 fps in a 1/12800 time base

    def test_exact_pixels_lossless(self, lossless_mkv):
        frames, _, _ = read_all(lossless_mkv.path, batch_size=4)
        np.testing.assert_array_equal(to_uint8_hwc(frames), lossless_mkv.frames)

    def test_content_of_lossy_clip(self, square_mp4):
        frames, _, _ = read_all(square_mp4.path)
        error = np.abs(to_uint8_hwc(frames).astype(float) - square_mp4.frames.astype(float)).mean()
        assert error < 3.0

    def test_info_and_time_base(self, square_mkv):
        reader = VideoReader(square_mkv.path)
        assert reader.info.num_frames == 30 and reader.num_frames == 30
        assert reader.time_base == reader.info.time_base == Fraction(1, 1000)
        _, pts, _ = read_all(square_mkv.path)
        assert pts == [40 * i for i in range(30)]

    def test_max_frames(self, square_mp4):
        reader = VideoReader(square_mp4.path, batch_size=4, max_frames=10)
        assert reader.num_frames == 10
        sizes = [b.frames.shape[0] for b in reader]
        assert sizes == [4, 4, 2]

    def test_reiterable(self, square_mp4):
        reader = VideoReader(square_mp4.path, batch_size=16)
        first = torch.cat([b.frames for b in reader])
        second = torch.cat([b.frames for b in reader])
        assert torch.equal(first, second) and first.shape[0] == 30

    def test_dtype_and_device(self, square_mp4):
        batch = next(iter(VideoReader(square_mp4.path, device="cpu", dtype=torch.float64, batch_size=2)))
        assert batch.frames.dtype == torch.float64 and batch.frames.device.type == "cpu"
        reference = next(iter(VideoReader(square_mp4.path, batch_size=2))).frames
        assert torch.allclose(batch.frames.float(), reference)

    def test_vfr_pts(self, vfr_mp4):
        _, pts, _ = read_all(vfr_mp4.path)
        assert pts == vfr_mp4.pts

    def test_gray_becomes_equal_rgb(self, gray_mkv):
        frames, _, _ = read_all(gray_mkv.path)
        assert torch.equal(frames[:, 0], frames[:, 1]) and torch.equal(frames[:, 1], frames[:, 2])
        np.testing.assert_array_equal(to_uint8_hwc(frames), gray_mkv.frames)

    def test_ten_bit_reduced_to_eight(self, tenbit_clip):
        frames, _, _ = read_all(tenbit_clip.path)
        assert frames.dtype == torch.float32 and frames.shape == (8, 3, 48, 64)
        values = frames * 255
        assert torch.allclose(values, values.round(), atol=1e-3)  # 8-bit steps
        error = np.abs(to_uint8_hwc(frames).astype(float) - tenbit_clip.frames.astype(float)).mean()
        assert error < 3.0

    def test_alpha_dropped(self, alpha_mov):
        frames, _, _ = read_all(alpha_mov.path)
        assert frames.shape == (6, 3, 48, 64)
        np.testing.assert_array_equal(to_uint8_hwc(frames), alpha_mov.frames[..., :3])

    def test_odd_size(self, odd_size_mkv):
        frames, _, _ = read_all(odd_size_mkv.path)
        assert frames.shape == (12, 3, 49, 65)
        np.testing.assert_array_equal(to_uint8_hwc(frames), odd_size_mkv.frames)

    def test_corrupt_raises_after_good_batches(self, corrupt_mp4):
        reader = VideoReader(corrupt_mp4.path, batch_size=2, strict=True)
        seen = 0
        with pytest.raises(CorruptVideoError, match="truncated.mp4: corrupt video data after frame"):
            for batch in reader:
                seen += batch.frames.shape[0]
        assert 0 < seen < 40  # streaming: the frames before the damage were delivered

    def test_garbage_mid_stream(self, tmp_path, noise_faststart_mp4):
        with av.open(noise_faststart_mp4.path) as container:
            packet = [p for p in container.demux(video=0) if p.size > 0][15]
            offset, size = packet.pos, packet.size
        data = bytearray(open(noise_faststart_mp4.path, "rb").read())
        data[offset : offset + size] = (
            np.random.default_rng(0).integers(0, 256, size, dtype=np.uint8).tobytes()
        )
        path = str(tmp_path / "garbled.mp4")
        open(path, "wb").write(bytes(data))
        seen = []
        with pytest.raises(CorruptVideoError, match="garbled.mp4: corrupt video data after frame"):
            for batch in VideoReader(path, batch_size=4, strict=True):
                seen.append(batch.frames.shape[0])
        assert 0 < sum(seen) < 40

    def test_early_end_warns(self, tmp_path, noise_faststart_mp4):
        full = noise_faststart_mp4.path
        with av.open(full) as container:
            packets = [p for p in container.demux(video=0) if p.size > 0]
        end = packets[20].pos + packets[20].size  # cut exactly after a packet: no damaged packet
        path = str(tmp_path / "cut.mp4")
        with open(full, "rb") as handle:
            open(path, "wb").write(handle.read()[:end])
        with pytest.warns(RuntimeWarning, match="ended after 21 of the 40 frames"):
            frames, _, _ = read_all(path)
        assert frames.shape[0] == 21

    def test_max_frames_stops_decoding(self, long_mp4):
        reader = VideoReader(long_mp4.path, batch_size=4, max_frames=6)
        decoded = []
        original = reader.decoder._decoded_frames

        def counting(*args):
            for frame in original(*args):
                decoded.append(frame.pts)
                yield frame

        reader.decoder._decoded_frames = counting
        assert sum(b.frames.shape[0] for b in reader) == 6
        assert len(decoded) == 6

    def test_lazy_decoding(self, long_mp4):
        reader = VideoReader(long_mp4.path, batch_size=4)
        decoded = []
        original = reader.decoder._decoded_frames

        def counting(*args):
            for frame in original(*args):
                decoded.append(frame.pts)
                yield frame

        reader.decoder._decoded_frames = counting
        batches = iter(reader)
        next(batches)
        assert len(decoded) == 4  # nothing decoded ahead of the consumer
        next(batches)
        assert len(decoded) == 8
        batches.close()

    def test_yielded_batches_are_not_retained(self, long_mp4):
        refs = []
        count = 0
        for batch in VideoReader(long_mp4.path, batch_size=4):
            refs.append(weakref.ref(batch.frames))
            count += batch.frames.shape[0]
            del batch
        gc.collect()
        assert count == 60 and len(refs) == 15
        assert all(ref() is None for ref in refs)

    def test_batches_do_not_alias(self, long_mp4):
        batches = list(VideoReader(long_mp4.path, batch_size=4))
        expected, _ = reference_decode(long_mp4.path)
        np.testing.assert_array_equal(to_uint8_hwc(torch.cat([b.frames for b in batches])), expected)

    def test_argument_errors(self, square_mp4, tmp_path, garbage_mp4):
        with pytest.raises(TypeError):
            VideoReader(square_mp4.path, batch_size=2.0)
        with pytest.raises(ValueError):
            VideoReader(square_mp4.path, batch_size=0)
        with pytest.raises(ValueError):
            VideoReader(square_mp4.path, max_frames=0)
        with pytest.raises(TypeError):
            VideoReader(square_mp4.path, dtype=torch.int32)
        with pytest.raises(VideoNotFoundError):
            VideoReader(str(tmp_path / "nope.mp4"))
        with pytest.raises(NotAVideoError):
            VideoReader(garbage_mp4)


class TestVideoWriter:
    def write_clip(self, path, frames_hwc, fps=25, pts=None, **kwargs):
        frames = torch.from_numpy(frames_hwc).permute(0, 3, 1, 2).float() / 255
        with VideoWriter(path, fps, frames.shape[3], frames.shape[2], **kwargs) as writer:
            for start in range(0, frames.shape[0], 8):
                chunk_pts = None if pts is None else pts[start : start + 8]
                writer.write(frames[start : start + 8], chunk_pts)
        return writer

    def test_constant_fps_round_trip(self, helpers, tmp_path):
        source = helpers.moving_square(30)
        path = str(tmp_path / "out.mp4")
        self.write_clip(path, source, fps=Fraction(30000, 1001))
        info = probe_video(path)
        assert info.num_frames == 30 and (info.width, info.height) == (64, 48)
        assert info.fps_fraction == Fraction(30000, 1001)
        assert info.codec == "h264" and info.pix_fmt == "yuv420p" and not info.has_audio
        decoded, _ = reference_decode(path)
        assert np.abs(decoded.astype(float) - source.astype(float)).mean() < 3.0
        times = frame_times(path)
        np.testing.assert_allclose(np.diff(times), 1001 / 30000, atol=1e-4)

    def test_float_fps_becomes_fraction(self, helpers, tmp_path):
        path = str(tmp_path / "out.mp4")
        self.write_clip(path, helpers.moving_square(5), fps=30000 / 1001)
        assert probe_video(path).fps_fraction == Fraction(30000, 1001)

    @pytest.mark.parametrize(
        "codec, pix_fmt, ext", [("libx264rgb", "rgb24", ".mp4"), ("ffv1", "bgr0", ".mkv")]
    )
    def test_lossless_round_trip(self, helpers, tmp_path, codec, pix_fmt, ext):
        if codec not in av.codecs_available:
            pytest.skip(f"no {codec} encoder")
        source = helpers.noise_frames(6, seed=11)
        path = str(tmp_path / f"lossless{ext}")
        self.write_clip(path, source, codec=codec, pix_fmt=pix_fmt, crf=0)
        frames, _, _ = read_all(path)
        np.testing.assert_array_equal(to_uint8_hwc(frames), source)

    def test_uint8_input_equals_float_input(self, helpers, tmp_path):
        source = helpers.noise_frames(3, seed=5)
        u8 = torch.from_numpy(source).permute(0, 3, 1, 2)
        paths = [str(tmp_path / "u8.mkv"), str(tmp_path / "float.mkv")]
        for path, frames in zip(paths, [u8, u8.float() / 255], strict=True):
            with VideoWriter(path, 25, 64, 48, codec="ffv1", pix_fmt="bgr0") as writer:
                writer.write(frames)
        assert torch.equal(read_all(paths[0])[0], read_all(paths[1])[0])

    def test_float_values_clamped(self, tmp_path):
        frames = torch.full((2, 3, 48, 64), 0.5)
        frames[:, 0] = 1.7
        frames[:, 2] = -0.3
        path = str(tmp_path / "clamped.mkv")
        with VideoWriter(path, 25, 64, 48, codec="ffv1", pix_fmt="bgr0") as writer:
            writer.write(frames)
        decoded, _, _ = read_all(path)
        assert torch.equal(decoded[:, 0], torch.ones_like(decoded[:, 0]))
        assert torch.equal(decoded[:, 2], torch.zeros_like(decoded[:, 2]))
        assert torch.all((decoded[:, 1] * 255).round() == 128)

    @pytest.mark.parametrize("ext, tolerance", [(".mp4", 0.0), (".mov", 0.0), (".mkv", 0.0005)])
    def test_vfr_pts_preserved(self, tmp_path, vfr_mp4, ext, tolerance):
        reader = VideoReader(vfr_mp4.path, batch_size=5)
        path = str(tmp_path / f"vfr{ext}")
        with VideoWriter(path, reader.info.fps_fraction, 64, 48, time_base=reader.time_base) as writer:
            for batch in reader:
                writer.write(batch.frames, batch.pts)
        assert writer.frames_written == len(vfr_mp4.pts)
        expected = [p / 12800 for p in vfr_mp4.pts]
        np.testing.assert_allclose(frame_times(path), expected, atol=tolerance + 1e-9)
        if ext != ".mkv":  # same time base: identical integer pts
            _, pts, _ = read_all(path)
            assert pts == vfr_mp4.pts

    def test_cfr_pts_in_custom_time_base(self, helpers, tmp_path):
        path = str(tmp_path / "tb.mp4")
        self.write_clip(path, helpers.moving_square(6), fps=25, time_base=Fraction(1, 90000))
        np.testing.assert_allclose(frame_times(path), [i / 25 for i in range(6)], atol=1e-6)

    @pytest.mark.parametrize("rotation", [90, -90, 180])
    def test_rotation_metadata(self, helpers, tmp_path, rotation):
        path = str(tmp_path / "rot.mp4")
        self.write_clip(path, helpers.moving_square(4), rotation=rotation)
        info = probe_video(path)
        assert info.rotation == rotation
        assert normalise_rotation(helpers.ffmpeg_reported_rotation(path)) == rotation  # it prints -180
        assert (info.width, info.height) == (64, 48)  # pixels are not rotated

    @pytest.mark.parametrize("ext", [".mp4", ".mov", ".mkv"])
    def test_sample_aspect_ratio(self, helpers, tmp_path, ext):
        path = str(tmp_path / f"sar{ext}")
        self.write_clip(path, helpers.moving_square(4), sample_aspect_ratio=Fraction(8, 9))
        assert probe_video(path).sample_aspect_ratio == Fraction(8, 9)

    def test_square_pixels_unstated(self, helpers, tmp_path):
        path = str(tmp_path / "square.mp4")
        self.write_clip(path, helpers.moving_square(4))
        assert probe_video(path).sample_aspect_ratio is None

    @pytest.mark.parametrize("bad, error", [(0, ValueError), (-1, ValueError), ("8:9", TypeError)])
    def test_bad_sample_aspect_ratio(self, tmp_path, bad, error):
        path = tmp_path / "never.mp4"
        with pytest.raises(error, match="sample_aspect_ratio"):
            VideoWriter(str(path), 25, 64, 48, sample_aspect_ratio=bad)
        assert not path.exists()

    def test_rotation_round_trip(self, tmp_path, rotated_mp4):
        info = probe_video(rotated_mp4.path)
        path = str(tmp_path / "copy.mov")
        with VideoWriter(path, info.fps_fraction, 64, 48, rotation=info.rotation) as writer:
            for batch in VideoReader(rotated_mp4.path):
                writer.write(batch.frames)
        assert probe_video(path).rotation == 90

    def test_odd_size_cropped_to_even(self, tmp_path, odd_size_mkv):
        path = str(tmp_path / "even.mp4")
        frames, _, _ = read_all(odd_size_mkv.path)
        with VideoWriter(path, 25, 65, 49) as writer:
            assert writer.output_size == (64, 48)
            writer.write(frames)
        out, _, _ = read_all(path)
        assert out.shape == (12, 3, 48, 64)
        assert (out - frames[:, :, :48, :64]).abs().mean() < 0.015  # cropped, not scaled

    def test_odd_size_kept_without_subsampling(self, tmp_path, odd_size_mkv):
        path = str(tmp_path / "odd.mkv")
        frames, _, _ = read_all(odd_size_mkv.path)
        with VideoWriter(path, 25, 65, 49, codec="ffv1", pix_fmt="bgr0") as writer:
            assert writer.output_size == (65, 49)
            writer.write(frames)
        assert torch.equal(read_all(path)[0], frames)

    def test_audio_remuxed_unchanged(self, tmp_path, audio_mp4):
        source_hash = sha256(audio_mp4.path)
        path = str(tmp_path / "with_audio.mp4")
        reader = VideoReader(audio_mp4.path, batch_size=4)
        with VideoWriter(
            path, reader.info.fps_fraction, 64, 48, time_base=reader.time_base, audio_from=audio_mp4.path
        ) as writer:
            assert writer.has_audio and not writer.audio_reencoded
            for batch in reader:
                writer.write(batch.frames, batch.pts)
        assert sha256(audio_mp4.path) == source_hash  # the input is never modified
        info = probe_video(path)
        assert info.audio.codec == "aac" and info.audio.sample_rate == 44100 and info.audio.channels == 2
        source, copied = audio_packets(audio_mp4.path), audio_packets(path)
        assert len(copied) == len(source)
        assert [p[2] for p in copied] == [p[2] for p in source]  # same bytes: no re-encode
        np.testing.assert_allclose([p[0] for p in copied], [p[0] for p in source], atol=1e-6)
        assert info.audio.duration == pytest.approx(probe_video(audio_mp4.path).audio.duration, abs=1 / 25)
        assert info.num_frames == 25

    def test_audio_interleaved_with_video(self, tmp_path, audio_mp4):
        path = str(tmp_path / "interleaved.mkv")
        reader = VideoReader(audio_mp4.path, batch_size=5)
        with VideoWriter(path, 25, 64, 48, time_base=reader.time_base, audio_from=audio_mp4.path) as writer:
            for batch in reader:
                writer.write(batch.frames, batch.pts)
        with av.open(path) as container:
            kinds = [p.stream.type for p in container.demux() if p.size > 0]
        last_video = len(kinds) - 1 - kinds[::-1].index("video")
        assert "audio" in kinds[: last_video // 2]  # audio is not all at the end
        source, copied = audio_packets(audio_mp4.path), audio_packets(path)
        assert [p[2] for p in copied] == [p[2] for p in source]
        # Matroska cannot store the negative start of AAC priming and shifts all streams alike: compare
        # audio times relative to the first video frame, to its 1 ms time base.
        source_sync = np.array([p[0] for p in source]) - frame_times(audio_mp4.path)[0]
        copied_sync = np.array([p[0] for p in copied]) - frame_times(path)[0]
        np.testing.assert_allclose(copied_sync, source_sync, atol=0.0011)

    def test_audio_reencoded_when_container_cannot_hold_it(self, tmp_path, pcm_u8_mkv):
        path = str(tmp_path / "from_pcm.mp4")
        with VideoWriter(path, 25, 64, 48, audio_from=pcm_u8_mkv.path) as writer:
            assert writer.audio_reencoded
            for batch in VideoReader(pcm_u8_mkv.path):
                writer.write(batch.frames)
        info = probe_video(path)
        assert info.audio.codec == "aac" and info.audio.channels == 1 and info.audio.sample_rate == 22050
        with av.open(path) as container:
            samples = sum(f.samples for f in container.decode(audio=0))
        # AAC adds its priming delay and pads the last frame: within 2 AAC frames of 1024 samples.
        assert abs(samples - 22050) <= 2 * 1024

    def test_no_audio_in_source(self, tmp_path, square_mp4):
        path = str(tmp_path / "silent.mp4")
        with VideoWriter(path, 25, 64, 48, audio_from=square_mp4.path) as writer:
            assert not writer.has_audio
            writer.write(torch.zeros(2, 3, 48, 64))
        assert not probe_video(path).has_audio

    def test_exception_leaves_no_file(self, tmp_path):
        path = str(tmp_path / "out.mp4")
        with pytest.raises(RuntimeError, match="boom"):
            with VideoWriter(path, 25, 64, 48) as writer:
                writer.write(torch.rand(4, 3, 48, 64))
                hidden = [n for n in os.listdir(tmp_path) if n.startswith(".out.tmp-") and n.endswith(".mp4")]
                assert len(hidden) == 1 and not os.path.exists(path)  # writing goes to the hidden file
                raise RuntimeError("boom")
        assert os.listdir(tmp_path) == []

    def test_existing_output_untouched_on_failure(self, tmp_path):
        path = str(tmp_path / "out.mp4")
        with open(path, "wb") as handle:
            handle.write(b"previous version")
        with pytest.raises(ValueError):
            with VideoWriter(path, 25, 64, 48) as writer:
                writer.write(torch.rand(2, 3, 48, 64))
                writer.write(torch.rand(2, 3, 40, 64))  # wrong size
        assert open(path, "rb").read() == b"previous version"
        assert os.listdir(tmp_path) == ["out.mp4"]

    def test_existing_output_replaced_on_success(self, helpers, tmp_path):
        path = str(tmp_path / "out.mp4")
        with open(path, "wb") as handle:
            handle.write(b"previous version")
        self.write_clip(path, helpers.moving_square(3))
        assert probe_video(path).num_frames == 3
        assert os.listdir(tmp_path) == ["out.mp4"]

    def test_writer_dropped_without_close(self, tmp_path):
        writer = VideoWriter(str(tmp_path / "out.mkv"), 25, 64, 48)
        writer.write(torch.rand(1, 3, 48, 64))
        del writer
        gc.collect()
        assert os.listdir(tmp_path) == []

    def test_no_frames(self, tmp_path):
        with pytest.raises(ValueError, match="no frames were written"):
            with VideoWriter(str(tmp_path / "out.mp4"), 25, 64, 48):
                pass
        assert os.listdir(tmp_path) == []

    def test_close_twice_and_write_after_close(self, tmp_path):
        path = str(tmp_path / "out.mp4")
        writer = VideoWriter(path, 25, 64, 48)
        writer.write(torch.rand(2, 3, 48, 64))
        writer.close()
        writer.close()
        assert probe_video(path).num_frames == 2
        with pytest.raises(ValueError, match="closed"):
            writer.write(torch.rand(1, 3, 48, 64))

    def test_write_argument_errors(self, tmp_path):
        with VideoWriter(str(tmp_path / "out.mp4"), 25, 64, 48) as writer:
            with pytest.raises(TypeError):
                writer.write(np.zeros((1, 3, 48, 64), np.float32))
            with pytest.raises(TypeError):
                writer.write(torch.zeros(1, 3, 48, 64, dtype=torch.int32))
            with pytest.raises(ValueError):
                writer.write(torch.zeros(3, 48, 64))
            with pytest.raises(ValueError):
                writer.write(torch.zeros(1, 4, 48, 64))
            with pytest.raises(ValueError, match="2 pts for 1 frames"):
                writer.write(torch.zeros(1, 3, 48, 64), [0, 1])
            with pytest.raises(TypeError):
                writer.write(torch.zeros(1, 3, 48, 64), [0.5])
            with pytest.raises(ValueError, match="increase strictly"):
                writer.write(torch.zeros(2, 3, 48, 64), [3, 3])
            writer.write(torch.zeros(2, 3, 48, 64), [0, 1])
            with pytest.raises(ValueError, match="increase strictly"):
                writer.write(torch.zeros(1, 3, 48, 64), [1])
            with pytest.raises(ValueError, match="every write"):
                writer.write(torch.zeros(1, 3, 48, 64))
            writer.write(torch.zeros(1, 3, 48, 64), [2])
        assert probe_video(str(tmp_path / "out.mp4")).num_frames == 3

    def test_constructor_errors(self, tmp_path, square_mp4):
        out = str(tmp_path / "out.mp4")
        with pytest.raises(TypeError):
            VideoWriter(out, "25", 64, 48)
        with pytest.raises(ValueError):
            VideoWriter(out, 0, 64, 48)
        with pytest.raises(ValueError):
            VideoWriter(out, 25, 0, 48)
        with pytest.raises(TypeError):
            VideoWriter(out, 25, 64.0, 48)
        with pytest.raises(TypeError):
            VideoWriter(out, 25, 64, 48, time_base=0.001)
        with pytest.raises(ValueError):
            VideoWriter(out, 25, 64, 48, pix_fmt="no_such_format")
        with pytest.raises(ValueError):
            VideoWriter(out, 25, 1, 1)  # 4:2:0 needs 2x2
        with pytest.raises(OutputPathError, match="unsupported output extension"):
            VideoWriter(str(tmp_path / "out.avi"), 25, 64, 48)
        with pytest.raises(OutputPathError, match="does not exist"):
            VideoWriter(str(tmp_path / "missing" / "out.mp4"), 25, 64, 48)
        with pytest.raises(OutputPathError, match="input file itself"):
            VideoWriter(square_mp4.path, 25, 64, 48, audio_from=square_mp4.path)
        with pytest.raises(VideoNotFoundError):
            VideoWriter(out, 25, 64, 48, audio_from=str(tmp_path / "no_audio_source.mp4"))
        assert os.listdir(tmp_path) == []  # failed constructors leave nothing behind


class TestReaderFormats:
    def test_gray_and_uint8(self, square_mp4):
        grey = next(iter(VideoReader(square_mp4.path, batch_size=4, pixel_format="gray")))
        rgb = next(iter(VideoReader(square_mp4.path, batch_size=4)))
        raw = next(iter(VideoReader(square_mp4.path, batch_size=4, dtype=torch.uint8)))
        assert grey.frames.shape[1] == 1 and rgb.frames.shape[1] == 3
        assert raw.frames.dtype == torch.uint8 and raw.frames.shape == rgb.frames.shape
        assert torch.allclose(raw.frames.float() / 255.0, rgb.frames, atol=1e-6)
        luma = (rgb.frames * torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(1, keepdim=True)
        assert (grey.frames - luma).abs().mean() < 0.03  # FFmpeg's own luma (limited range rounding)
        with pytest.raises(ValueError):
            VideoReader(square_mp4.path, pixel_format="yuv420p")


def reference_planes(path: str) -> np.ndarray:
    """Every frame of ``path`` as PyAV's packed yuv420p array ``(T, H * 3 / 2, W)``."""
    with av.open(path) as container:
        return np.stack([f.to_ndarray(format="yuv420p") for f in container.decode(video=0)])


class TestPlanarFormats:
    def test_luma_is_the_stored_plane(self, square_mp4):
        luma = torch.cat([b.frames for b in VideoReader(square_mp4.path, batch_size=8, pixel_format="luma",
                                                        dtype=torch.uint8)])
        planes = reference_planes(square_mp4.path)
        assert luma.shape == (30, 1, 48, 64)
        np.testing.assert_array_equal(luma[:, 0].numpy(), planes[:, :48])  # limited range, unconverted
        grey = next(iter(VideoReader(square_mp4.path, batch_size=8, pixel_format="gray", dtype=torch.uint8)))
        assert not torch.equal(grey.frames, luma[:8])  # 'gray' is FFmpeg's full-range conversion

    def test_luma_of_a_ten_bit_file_is_converted(self, tenbit_clip):
        luma = next(iter(VideoReader(tenbit_clip.path, batch_size=4, pixel_format="luma")))
        grey = next(iter(VideoReader(tenbit_clip.path, batch_size=4, pixel_format="gray")))
        assert torch.equal(luma.frames, grey.frames)

    def test_yuv420p_is_packed_i420(self, square_mp4):
        batches = list(VideoReader(square_mp4.path, batch_size=8, pixel_format="yuv420p", dtype=torch.uint8))
        frames = torch.cat([b.frames for b in batches])
        assert frames.shape == (30, 72, 64) and frames.dtype == torch.uint8
        np.testing.assert_array_equal(frames.numpy(), reference_planes(square_mp4.path))
        assert batches[0].frames.data_ptr() != batches[1].frames.data_ptr()

    def test_yuv420p_errors(self, square_mp4, odd_size_mkv):
        with pytest.raises(ValueError, match="uint8"):
            VideoReader(square_mp4.path, pixel_format="yuv420p")
        with pytest.raises(ValueError, match="odd size"):
            VideoReader(odd_size_mkv.path, pixel_format="yuv420p", dtype=torch.uint8)
        with pytest.raises(ValueError, match="pixel_format"):
            VideoReader(square_mp4.path, pixel_format="bgr24")

    def test_write_yuv420_lossless_round_trip(self, helpers, tmp_path):
        source = helpers.noise_frames(5, seed=3)
        src_path = str(tmp_path / "src.mkv")
        with VideoWriter(src_path, 25, 64, 48, crf=0) as writer:  # x264 crf 0: lossless in yuv420p
            writer.write(torch.from_numpy(source).permute(0, 3, 1, 2))
        planes = torch.from_numpy(reference_planes(src_path))
        info = probe_video(src_path)
        out = str(tmp_path / "out.mkv")
        with VideoWriter(out, 25, 64, 48, crf=0, color=info.color) as writer:
            writer.write_yuv420(planes[:2], pts=[0, 1])
            writer.write_yuv420(planes[2:], pts=[2, 3, 4])
        np.testing.assert_array_equal(reference_planes(out), planes.numpy())
        assert probe_video(out).color == info.color

    def test_write_yuv420_odd_chroma_width_and_reused_buffer(self, helpers, tmp_path):
        # the planes go to the encoder without a copy: rows of an odd chroma width (33) are unaligned, and the
        # caller may overwrite its buffer as soon as write_yuv420 returns
        source = helpers.noise_frames(6, height=50, width=66, seed=5)
        src_path = str(tmp_path / "src.mkv")
        with VideoWriter(src_path, 25, 66, 50, crf=0) as writer:
            writer.write(torch.from_numpy(source).permute(0, 3, 1, 2))
        planes = torch.from_numpy(reference_planes(src_path))
        out = str(tmp_path / "out.mkv")
        buffer = torch.empty_like(planes[:1])
        with VideoWriter(out, 25, 66, 50, crf=0, color=probe_video(src_path).color) as writer:
            for i in range(planes.shape[0]):
                buffer.copy_(planes[i:i + 1])
                writer.write_yuv420(buffer, pts=[i])
                buffer.fill_(0)
        np.testing.assert_array_equal(reference_planes(out), planes.numpy())

    def test_color_tags_are_stored(self, helpers, tmp_path):
        from stn_stab.io.probe import ColorTags

        tags = ColorTags(colorspace=1, color_range=2, color_primaries=1, color_trc=1)  # BT.709, full range
        out = str(tmp_path / "tagged.mp4")
        planes = torch.full((2, 72, 64), 128, dtype=torch.uint8)
        with VideoWriter(out, 25, 64, 48, color=tags) as writer:
            writer.write_yuv420(planes)
        assert probe_video(out).color == tags and tags.full_range

    def test_write_yuv420_errors(self, tmp_path):
        out = str(tmp_path / "bad.mp4")
        with VideoWriter(out, 25, 64, 48) as writer:
            with pytest.raises(TypeError, match="uint8"):
                writer.write_yuv420(torch.zeros(1, 72, 64))
            writer.write_yuv420(torch.zeros(1, 72, 64, dtype=torch.uint8))
        with VideoWriter(out, 25, 64, 48) as writer:
            with pytest.raises(ValueError, match="shape"):
                writer.write_yuv420(torch.zeros(1, 48, 64, dtype=torch.uint8))
            writer.write_yuv420(torch.zeros(1, 72, 64, dtype=torch.uint8))  # still usable
        with VideoWriter(str(tmp_path / "odd.mkv"), 25, 63, 48, pix_fmt="yuv444p") as writer:
            with pytest.raises(ValueError, match="yuv420p"):
                writer.write_yuv420(torch.zeros(1, 72, 64, dtype=torch.uint8))
            writer.write(torch.zeros(1, 3, 48, 63))


class TestDecodeThreads:
    def test_same_frames_single_threaded(self, square_mp4):
        auto = torch.cat([b.frames for b in VideoReader(square_mp4.path, batch_size=8, pixel_format="luma")])
        single = torch.cat([b.frames for b in VideoReader(square_mp4.path, batch_size=8, pixel_format="luma",
                                                          decode_threads=1)])
        assert torch.equal(auto, single)

    def test_errors(self, square_mp4):
        with pytest.raises(ValueError, match="decode_threads"):
            VideoReader(square_mp4.path, decode_threads=-1)
        for bad in (1.5, True):
            with pytest.raises(TypeError, match="decode_threads"):
                VideoReader(square_mp4.path, decode_threads=bad)


class TestShrinkingReader:
    def test_block_means(self, square_mp4):
        full = torch.cat([b.frames for b in VideoReader(square_mp4.path, batch_size=8, pixel_format="luma",
                                                        dtype=torch.uint8)])
        reader = VideoReader(square_mp4.path, batch_size=8, pixel_format="luma", dtype=torch.uint8, shrink=5)
        small = torch.cat([b.frames for b in reader])
        assert reader.output_size == (12, 9) and small.shape == (30, 1, 9, 12)  # 64x48 // 5, remainder dropped
        expected = torch.nn.functional.avg_pool2d(full[:, :, :45, :60].float(), 5)
        assert (small.float() - expected).abs().max() <= 0.5  # rounded to uint8

    def test_float_frames(self, square_mp4):
        frames = next(iter(VideoReader(square_mp4.path, batch_size=4, pixel_format="gray", shrink=2))).frames
        assert frames.shape == (4, 1, 24, 32) and frames.dtype == torch.float32 and 0.0 <= frames.min()

    def test_errors(self, square_mp4):
        with pytest.raises(ValueError, match="shrink"):
            VideoReader(square_mp4.path, shrink=2)  # rgb24
        with pytest.raises(ValueError, match="shrink"):
            VideoReader(square_mp4.path, pixel_format="luma", shrink=0)


class _FailingContainer:
    """An output container whose writes fail as a full disk makes FFmpeg's fail (the error names the file)."""

    def __init__(self, real, path: str) -> None:
        self._real, self._path = real, path

    def mux(self, packet) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", self._path)

    def __getattr__(self, name):
        return getattr(self._real, name)


class TestWriteErrors:
    """Errors of writing name the output path, never the temporary file, which is deleted."""

    def test_no_space_left_names_the_output(self, tmp_path):
        path = str(tmp_path / "out.mp4")
        writer = VideoWriter(path, 25, 64, 48)
        writer._container = _FailingContainer(writer._container, writer._file.temp_path)
        with pytest.raises(OutputWriteError) as caught:
            for _ in range(10):  # the encoder gives its first packet after a few frames
                writer.write(torch.rand(4, 3, 48, 64))
            writer.close()
        assert str(caught.value) == f"{path}: cannot write the video (no space left on the device)"
        assert caught.value.errno == errno.ENOSPC
        assert os.listdir(tmp_path) == []

    def test_file_size_limit(self, tmp_path):
        # a real write error of FFmpeg: the process may not write files over 20 kB (RLIMIT_FSIZE)
        resource = pytest.importorskip("resource")
        path = str(tmp_path / "big.mp4")
        script = (
            "import resource, signal, torch\n"
            "from stn_stab.io.video import VideoWriter\n"
            "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))\n"
            "try:\n"
            f"    with VideoWriter({path!r}, 25, 64, 48, crf=0) as writer:\n"
            "        for _ in range(20):\n"
            "            writer.write(torch.randint(0, 256, (4, 3, 48, 64), dtype=torch.uint8))\n"
            "except OSError as err:\n"
            "    print(type(err).__name__, err)\n"
        )
        assert resource.RLIMIT_FSIZE is not None
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
        result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
        assert result.returncode == 0, result.stderr
        assert result.stdout.strip() == f"OutputWriteError {path}: cannot write the video (file too large (a " \
                                        "file-size limit?))"
        assert os.listdir(tmp_path) == []
