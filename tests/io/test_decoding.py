"""FrameDecoder: torch-free frames and timestamps, the same as VideoReader's."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from stn_stab.io.decoding import DecoderConfig, FrameDecoder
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
