"""output_pixel_format: the input's chroma and bit depth kept where the encoder has them."""

import dataclasses

import pytest
import torch

from stn_stab.io.formats import chroma_and_depth, output_pixel_format
from stn_stab.io.probe import probe_video
from stn_stab.io.video import VideoWriter


class TestChromaAndDepth:
    @pytest.mark.parametrize("pix_fmt, expected", [
        ("yuv420p", ("4:2:0", 8)), ("yuvj420p", ("4:2:0", 8)), ("nv12", ("4:2:0", 8)),
        ("yuv422p", ("4:2:2", 8)), ("yuv444p", ("4:4:4", 8)), ("yuv420p10le", ("4:2:0", 10)),
        ("yuv422p10le", ("4:2:2", 10)), ("yuv444p12le", ("4:4:4", 12)), ("gbrp10le", ("4:4:4", 10)),
        ("rgb24", ("4:4:4", 8)), ("gray", ("4:4:4", 8)), ("yuva420p", ("4:2:0", 8)), ("nonsense", ("4:2:0", 8)),
    ])
    def test_values(self, pix_fmt, expected):
        assert chroma_and_depth(pix_fmt) == expected


class TestOutputPixelFormat:
    def _info(self, square_mp4, pix_fmt):
        return dataclasses.replace(probe_video(square_mp4.path), pix_fmt=pix_fmt)

    @pytest.mark.parametrize("pix_fmt, expected", [
        ("yuv420p", "yuv420p"), ("yuv444p", "yuv444p"), ("yuv422p", "yuv422p"), ("yuv420p10le", "yuv420p10le"),
        ("yuv444p10le", "yuv444p10le"), ("rgb24", "yuv444p"), ("gbrp10le", "yuv444p10le"),
    ])
    def test_libx264_keeps(self, square_mp4, pix_fmt, expected):
        chosen = output_pixel_format(self._info(square_mp4, pix_fmt), "libx264")
        assert chosen.pix_fmt == expected and chosen.loss is None

    def test_deeper_than_the_encoder(self, square_mp4):
        chosen = output_pixel_format(self._info(square_mp4, "yuv444p12le"), "libx264")
        assert chosen.pix_fmt == "yuv444p10le"
        assert chosen.loss == "libx264 cannot store 4:4:4 at 12 bits; written as 4:4:4 at 10 bits"

    def test_encoder_without_the_chroma(self, square_mp4):
        chosen = output_pixel_format(self._info(square_mp4, "yuv444p10le"), "mpeg4")
        assert chosen.pix_fmt == "yuv420p"
        assert chosen.loss == "mpeg4 cannot store 4:4:4 at 10 bits; written as 4:2:0 at 8 bits"

    def test_unknown_encoder(self, square_mp4):
        with pytest.raises(ValueError, match="not a video encoder"):
            output_pixel_format(self._info(square_mp4, "yuv420p"), "no-such-encoder")

    @pytest.mark.parametrize("encoded", ["yuv444p", "yuv420p10le"])
    def test_written_file_has_that_format(self, tmp_path, helpers, encoded):
        source = helpers.encode_video(str(tmp_path / f"in_{encoded}.mp4"), helpers.moving_square(4), "libx264",
                                      encoded)
        info = probe_video(source.path)
        chosen = output_pixel_format(info)
        assert chosen.pix_fmt == encoded and chosen.loss is None
        out = str(tmp_path / "out.mp4")
        with VideoWriter(out, 25, 64, 48, pix_fmt=chosen.pix_fmt) as writer:
            writer.write(torch.rand(4, 3, 48, 64))
        written = probe_video(out)
        assert written.pix_fmt == encoded and written.bit_depth == info.bit_depth
