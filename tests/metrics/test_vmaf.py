import os
import stat

import pytest
import torch
from kornia.filters import gaussian_blur2d

from stn_stab.data.procedural import dead_leaves
from stn_stab.io import VideoWriter
from stn_stab.metrics.functional import find_vmaf_ffmpeg, vmaf, vmaf_available
from stn_stab.metrics.functional import vmaf as vmaf_module_function
from stn_stab.metrics.functional.vmaf import _filter_graph

needs_vmaf = pytest.mark.skipif(not vmaf_available(), reason="no FFmpeg with libvmaf")


def _write(path, frames: torch.Tensor) -> str:
    """Encode ``(T, 3, H, W)`` frames losslessly (x264 crf 0, 4:4:4, so odd sizes stay) at 10 fps."""
    with VideoWriter(path, fps=10, width=frames.shape[-1], height=frames.shape[-2], crf=0,
                     pix_fmt="yuv444p") as writer:
        writer.write(frames)
    return os.fspath(path)


@pytest.fixture(scope="module")
def frames() -> torch.Tensor:
    """Ten 96 x 64 frames of a dead-leaves scene panning diagonally, 1 px per frame."""
    scene = dead_leaves(80, 120, torch.Generator().manual_seed(0))
    return torch.stack([scene[:, i:i + 64, i:i + 96] for i in range(10)])


@pytest.fixture(scope="module")
def reference(frames, tmp_path_factory) -> str:
    return _write(tmp_path_factory.mktemp("vmaf") / "reference.mp4", frames)


class TestVmaf:
    @needs_vmaf
    def test_identical_is_about_100(self, reference):
        score = vmaf(reference, reference)
        assert isinstance(score, float) and 95.0 < score <= 100.0

    @needs_vmaf
    def test_blur_is_much_lower(self, frames, reference, tmp_path):
        blurred = _write(tmp_path / "blurred.mp4", gaussian_blur2d(frames, (9, 9), (3.0, 3.0)))
        assert vmaf(blurred, reference) < 50.0

    @needs_vmaf
    def test_reference_is_centre_cropped_to_the_output(self, frames, reference, tmp_path):
        # The output is the centre 84 x 56 of the ground truth (offsets 6 and 4, as center_crop_to_match), and
        # 85 x 57 with odd margins (offset 5 and 3, extra pixel at the right / bottom): both score as identical.
        crop = _write(tmp_path / "crop.mp4", frames[:, :, 4:60, 6:90])
        assert vmaf(crop, reference) > 95.0
        odd = _write(tmp_path / "odd.mp4", frames[:, :, 3:60, 5:90])
        assert vmaf(odd, reference) > 95.0
        shifted = _write(tmp_path / "shifted.mp4", frames[:, :, 5:61, 7:91])  # 1 px off the centre crop
        assert vmaf(shifted, reference) < vmaf(crop, reference) - 5.0

    @needs_vmaf
    def test_larger_output_is_scaled(self, frames, reference, tmp_path):
        upscaled = torch.nn.functional.interpolate(frames, size=(128, 192), mode="bicubic", align_corners=False)
        score = vmaf(_write(tmp_path / "large.mp4", upscaled.clamp(0.0, 1.0)), reference)
        assert 50.0 < score <= 100.0

    def test_unavailable_is_none(self, reference, tmp_path, monkeypatch):
        missing = os.fspath(tmp_path / "no-such-ffmpeg")
        assert vmaf(reference, reference, ffmpeg=missing) is None
        assert not vmaf_available(missing) and find_vmaf_ffmpeg(missing) is None
        # With neither imageio-ffmpeg's binary nor one on PATH, the search finds nothing either.
        import imageio_ffmpeg

        monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", lambda: missing)
        monkeypatch.setattr("shutil.which", lambda name: None)
        assert vmaf_module_function(reference, reference) is None
        assert not vmaf_available()

    def test_ffmpeg_without_libvmaf_is_none(self, reference, tmp_path):
        fake = tmp_path / "ffmpeg"
        fake.write_text("#!/bin/sh\necho 'Filters:'\necho ' ... scale             V->V       Scale the input.'\n")
        fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
        assert not vmaf_available(os.fspath(fake))
        assert vmaf(reference, reference, ffmpeg=os.fspath(fake)) is None

    def test_errors(self, reference, tmp_path):
        with pytest.raises(FileNotFoundError):
            vmaf(os.fspath(tmp_path / "missing.mp4"), reference)
        with pytest.raises(ValueError, match="n_threads"):
            vmaf(reference, reference, n_threads=0)

    def test_filter_graph(self):
        smaller = _filter_graph((84, 56), (96, 64), "vmaf.json", 1)
        assert "crop=w=84:h=56:x=6:y=4:exact=1" in smaller and "scale" not in smaller
        assert "libvmaf=log_fmt=json:log_path=vmaf.json" in smaller
        larger = _filter_graph((100, 70), (96, 64), "vmaf.json", 2)
        assert "crop=w=96:h=64:x=0:y=0" in larger and "scale=w=96:h=64" in larger
        mixed = _filter_graph((90, 70), (96, 64), "vmaf.json", 1)
        assert "crop=w=90:h=64:x=3:y=0" in mixed and "scale=w=90:h=64" in mixed
