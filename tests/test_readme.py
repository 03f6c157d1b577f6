"""The README's Python code blocks run as written, in a folder with the ``shaky.mp4`` they read."""

import os
import re

import pytest
import torch

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")


def python_blocks(text: str):
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


class TestReadmePython:
    def test_there_is_a_block(self):
        with open(README, encoding="utf-8") as fh:
            assert len(python_blocks(fh.read())) >= 1

    def test_blocks_run(self, tmp_path, monkeypatch):
        import stn_stab
        from stn_stab.data.procedural import render_scene_video
        from stn_stab.data.synthetic_video import make_unsteady_video

        gen = torch.Generator().manual_seed(0)
        pair = make_unsteady_video(render_scene_video(24, 96, 128, gen), gen, crop_ratio=0.0)
        stn_stab.write_video(str(tmp_path / "shaky.mp4"), pair.unstable, fps=30.0)
        monkeypatch.chdir(tmp_path)
        with open(README, encoding="utf-8") as fh:
            blocks = python_blocks(fh.read())
        namespace: dict = {}
        for block in blocks:
            exec(compile(block, README, "exec"), namespace)  # noqa: S102 - the README's own code
        # what the blocks say they make
        assert namespace["report"].frames == 24 and namespace["report"].ok
        assert os.path.getsize(tmp_path / "stable.mp4") > 0
        frames, info = namespace["frames"], namespace["info"]
        assert frames.shape == (24, 3, 96, 128) and 0.0 <= float(frames.min()) <= float(frames.max()) <= 1.0
        assert info.fps == pytest.approx(30.0)
        assert namespace["stable"].shape[0] == 24
        back, _ = stn_stab.read_video("stable_frames.mp4")
        assert back.shape == namespace["stable"].shape
