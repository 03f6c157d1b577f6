import json
import os

import av
import numpy as np
import pytest

from stn_stab.cli import make_dataset as cli
from stn_stab.data.dataset import load_dataset, read_params

CLIPS = "/work/shared/data/clips"
SMALL = ["--procedural", "1", "--frames", "4", "--size", "48x40"]


def encode(path: str, num_frames: int, width: int = 48, height: int = 40) -> str:
    rng = np.random.default_rng(0)
    with av.open(path, "w") as container:
        stream = container.add_stream("libx264", rate=25, options={"crf": "0", "preset": "ultrafast"})
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        for _ in range(num_frames):
            image = rng.integers(60, 255, (height, width, 3), dtype=np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)
    return path


def one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("stn-stab: error: ") and "Traceback" not in captured.err
    return lines[0]


class TestMakeDatasetCommand:
    def test_procedural_quiet(self, tmp_path, capsys):
        out = str(tmp_path / "ds")
        assert cli.main(["--out", out, "--quiet", "--seed", "4"] + SMALL) == 0
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err == ""
        (video,) = load_dataset(out)
        assert video.category == "procedural-pan" and video.num_frames == 4
        with open(os.path.join(out, "manifest.json")) as fh:
            assert json.load(fh)["seed"] == 4

    def test_summary_and_options(self, tmp_path, capsys):
        source = encode(str(tmp_path / "a.mp4"), 6)
        out = str(tmp_path / "ds")
        code = cli.main(["--stable", source, "--out", out, "--category", "walking", "--static", "--max-angle", "0.5",
                         "--max-shift", "0.02", "--max-scale", "0.01", "--ewma-alpha", "0.8", "--crf", "10",
                         "--max-frames", "5", "--batch-size", "2"])
        assert code == 0
        assert capsys.readouterr().out.strip() == f"{out}: 1 video pair(s), 5 frames (1 walking)"
        (video,) = load_dataset(out)
        assert video.category == "walking" and video.num_frames == 5 and video.fps == 25.0
        assert read_params(video).prev_homo_cur is not None
        with open(os.path.join(out, "manifest.json")) as fh:
            settings = json.load(fh)["settings"]
        assert settings["shake"]["max_angle_deg"] == 0.5 and settings["ewma_alpha"] == 0.8
        assert settings["codec"]["crf"] == 10 and settings["max_frames"] == 5
        assert float(np.abs(read_params(video).shake[:, 1]).max()) <= np.radians(0.5)

    def test_pool(self, tmp_path):
        pool = tmp_path / "pool.csv"
        pool.write_text("1.0,0.0,2.0,0.0,1.0,-1.0\n0.999,0.01,-1.0,-0.01,0.999,1.5\n")
        out = str(tmp_path / "ds")
        assert cli.main(["--out", out, "--quiet", "--pool", str(pool), "--pool-size", "200x100"] + SMALL) == 0
        with open(os.path.join(out, "manifest.json")) as fh:
            shake = json.load(fh)["settings"]["shake"]
        assert shake["source"] == "pool" and shake["measured_size"] == [200, 100]

    def test_errors(self, tmp_path, capsys):
        out = str(tmp_path / "ds")
        junk = tmp_path / "junk.mp4"
        junk.write_bytes(b"\x00garbage" * 50)
        one = encode(str(tmp_path / "one.mp4"), 1)
        good = encode(str(tmp_path / "good.mp4"), 3)
        full = tmp_path / "full"
        full.mkdir()
        (full / "keep.txt").write_text("x")
        cases = [
            (["--stable", str(tmp_path / "missing.mp4"), "--out", out], "missing.mp4"),
            (["--stable", str(junk), "--out", out], "junk.mp4"),
            (["--stable", one, "--out", out], "one.mp4"),
            (["--out", str(full)] + SMALL, "not empty"),
            (["--stable", good, good, "--category", "a", "b", "c", "--out", out], "--category"),
            (["--out", out, "--crf", "99"] + SMALL, "--crf"),
            (["--out", out, "--ewma-alpha", "0"] + SMALL, "--ewma-alpha"),
            (["--out", out, "--max-shift", "-1"] + SMALL, "--max-shift"),
            (["--out", out, "--pool", str(tmp_path / "none.json")] + SMALL, "none.json"),
            (["--out", out, "--static"] + SMALL, "--static"),
            (["--stable", good, "--out", out, "--crop", "0.0"], "black borders"),
            (["--out", str(tmp_path / "no" / "parent")] + SMALL, "parent"),
        ]
        for argv, needle in cases:
            assert cli.main(argv) == 2, argv
            assert needle in one_error_line(capsys)
        assert not os.path.exists(out) and os.listdir(full) == ["keep.txt"]
        assert junk.read_bytes() == b"\x00garbage" * 50

    def test_bad_size_is_usage_error(self, tmp_path):
        with pytest.raises(SystemExit) as info:
            cli.main(["--out", str(tmp_path / "ds"), "--size", "big"])
        assert info.value.code == 2

    def test_add_arguments_and_run(self, tmp_path):
        import argparse

        parser = argparse.ArgumentParser()
        cli.add_arguments(parser)
        args = parser.parse_args(["--out", str(tmp_path / "ds"), "--quiet"] + SMALL)
        assert cli.run(args) == 0 and len(load_dataset(str(tmp_path / "ds"))) == 1


@pytest.mark.skipif(not all(os.path.exists(os.path.join(CLIPS, n)) for n in ("bikes.mp4", "carphone_pristine.mp4")),
                    reason="shared real clips not available")
def test_real_clips(tmp_path):
    out = str(tmp_path / "ds")
    stable = [os.path.join(CLIPS, "bikes.mp4"), os.path.join(CLIPS, "carphone_pristine.mp4")]
    assert cli.main(["--stable", *stable, "--out", out, "--max-frames", "6", "--quiet", "--category", "a", "b"]) == 0
    videos = load_dataset(out)
    assert [v.category for v in videos] == ["a", "b"] and [v.num_frames for v in videos] == [6, 6]
    assert [v.source for v in videos] == stable
    assert (videos[0].width, videos[0].height) < (640, 272) and videos[1].width < 176
    for video in videos:
        params = read_params(video)
        assert params.prev_homo_cur is None and params.shaky_homo_stable.shape == (6, 3, 3)
        with av.open(video.unstable_path) as container:
            stream = container.streams.video[0]
            assert (stream.width, stream.height) == (video.width, video.height)
