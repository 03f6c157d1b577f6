"""``stn-stab demo``: a shaky clip with known motion, its stabilisation and the SSIM line."""

import os
import re

import av
import pytest


def frame_count_and_audio(path):
    with av.open(path) as container:
        return sum(1 for _ in container.decode(video=0)), len(container.streams.audio)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory, helpers):
    folder = str(tmp_path_factory.mktemp("demo") / "out")  # the demo makes the folder
    result = helpers.run_main(["demo", "--out-dir", folder, "--frames", "30", "--size", "160x120", "--quiet",
                               "--batch-size", "8"])
    result.folder = folder
    return result


class TestDemo:
    def test_exit_and_score_lines(self, demo_run):
        assert demo_run.code == 0, demo_run.err
        assert demo_run.err == ""
        ssim_line, itf_line = demo_run.out.splitlines()
        match = re.fullmatch(r"demo: SSIM to ground truth: shaky (\d\.\d{3}) -> stabilised (\d\.\d{3})  \((.*)\)",
                             ssim_line)
        assert match is not None, ssim_line
        assert all(0.0 < float(match.group(i)) < 1.0 for i in (1, 2))
        assert match.group(3) == os.path.join(demo_run.folder, "stable.mp4")
        match = re.fullmatch(r"demo: interframe PSNR \(ITF\): shaky (\d+\.\d\d) dB -> stabilised (\d+\.\d\d) dB",
                             itf_line)
        assert match is not None, itf_line
        assert all(5.0 < float(match.group(i)) < 60.0 for i in (1, 2))

    def test_writes_the_three_clips(self, demo_run, helpers):
        assert sorted(os.listdir(demo_run.folder)) == ["ground_truth.mp4", "shaky.mp4", "stable.mp4"]
        assert frame_count_and_audio(os.path.join(demo_run.folder, "shaky.mp4")) == (30, 1)
        assert frame_count_and_audio(os.path.join(demo_run.folder, "ground_truth.mp4")) == (30, 0)
        assert frame_count_and_audio(os.path.join(demo_run.folder, "stable.mp4")) == (30, 1)  # audio kept
        with av.open(os.path.join(demo_run.folder, "stable.mp4")) as container:
            stream = container.streams.video[0]
            assert (stream.width, stream.height) == (144, 108)  # the 10 % crop of 160x120

    @pytest.mark.parametrize("extra, fragment", [
        (["--size", "160"], "--size must be WxH"),
        (["--size", "16x16"], "each side must be >= 32"),
        (["--frames", "1"], "--frames must be >= 2"),
    ])
    def test_bad_arguments(self, extra, fragment, tmp_path, helpers):
        result = helpers.run_main(["demo", "--out-dir", str(tmp_path / "d"), *extra])
        helpers.assert_one_line_error(result, fragment)
        assert not os.path.exists(tmp_path / "d")

    def test_out_dir_is_a_file(self, tmp_path, helpers):
        (tmp_path / "d").write_text("x")
        result = helpers.run_main(["demo", "--out-dir", str(tmp_path / "d"), "--frames", "4", "--size", "64x48"])
        helpers.assert_one_line_error(result, "File exists")
