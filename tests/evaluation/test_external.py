import os
import stat
import sys

import pytest

from stn_stab.evaluation import external
from stn_stab.evaluation.external import (
    ENCODE_ARGS,
    PEERS,
    ffmpeg_filters,
    find_ffmpeg,
    peer_availability,
    peer_commands,
    run_peer,
)
from stn_stab.io import probe_video

FFMPEG = find_ffmpeg()
HAS_PEERS = FFMPEG is not None and all(reason is None for reason in peer_availability(FFMPEG).values())


def _fake_ffmpeg(folder, filters):
    """A script that answers ``-filters`` like an ffmpeg built with only ``filters``."""
    path = os.path.join(folder, "ffmpeg")
    lines = "".join(f" .. {name:<18} V->V       fake\\n" for name in filters)
    with open(path, "w") as fh:
        fh.write(f"#!{sys.executable}\nimport sys\nsys.stdout.write('Filters:\\n{lines}')\n")
    os.chmod(path, os.stat(path).st_mode | stat.S_IEXEC)
    return path


class TestFindFfmpeg:
    def test_path_fallback_and_none(self, monkeypatch, tmp_path):
        monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
        monkeypatch.setenv("PATH", str(tmp_path))
        assert find_ffmpeg() is None
        fake = _fake_ffmpeg(str(tmp_path), ["deshake"])
        assert find_ffmpeg() == fake


class TestPeerAvailability:
    def test_no_ffmpeg(self):
        reasons = peer_availability(None)
        assert set(reasons) == set(PEERS)
        assert all("no ffmpeg" in reason for reason in reasons.values())

    def test_missing_filter(self, tmp_path):
        fake = _fake_ffmpeg(str(tmp_path), ["deshake", "scale"])
        assert ffmpeg_filters(fake) == frozenset({"deshake", "scale"})
        reasons = peer_availability(fake)
        assert reasons["deshake"] is None
        assert "vidstabdetect" in reasons["vid.stab"] and "vidstabtransform" in reasons["vid.stab"]

    def test_broken_ffmpeg(self, tmp_path):
        reasons = peer_availability(os.path.join(str(tmp_path), "missing"))
        assert all("failed" in reason for reason in reasons.values())


class TestPeerCommands:
    def test_vidstab_two_passes_deshake_one(self):
        detect, transform = peer_commands("vid.stab", "ffmpeg", "in.mp4", "out.mp4", threads=2)
        assert "vidstabdetect=result=vidstab.trf" in detect and detect[-3:] == ["-f", "null", "-"]
        assert "vidstabtransform=input=vidstab.trf" in transform
        assert transform[-len(ENCODE_ARGS) - 1:] == [*ENCODE_ARGS, "out.mp4"]
        (deshake,) = peer_commands("deshake", "ffmpeg", "in.mp4", "out.mp4")
        assert deshake[deshake.index("-vf") + 1] == "deshake"
        assert deshake[deshake.index("-threads") + 1] == "1"

    def test_unknown_peer(self, tmp_path):
        with pytest.raises(ValueError, match="unknown peer"):
            peer_commands("x", "ffmpeg", "a", "b")
        with pytest.raises(ValueError, match="unknown peer"):
            run_peer("x", "ffmpeg", "a", "b", str(tmp_path))


@pytest.mark.skipif(not HAS_PEERS, reason="no ffmpeg with vid.stab and deshake")
class TestRunPeer:
    @pytest.mark.parametrize("name", list(PEERS))
    def test_stabilises_a_clip(self, name, tiny_dataset, tmp_path):
        inp = os.path.join(tiny_dataset, "00000", "unstable.mp4")
        out = os.path.join(str(tmp_path), "out.mp4")
        stats = run_peer(name, FFMPEG, inp, out, str(tmp_path))
        assert stats.returncode == 0, stats.stderr
        info, source = probe_video(out), probe_video(inp)
        assert (info.num_frames, info.width, info.height) == (source.num_frames, source.width, source.height)
        assert 1 < stats.peak_rss_mb < 500
        assert sorted(os.listdir(str(tmp_path))) == ["out.mp4"]  # no transforms file left

    def test_failure_is_reported(self, tmp_path):
        stats = run_peer("vid.stab", FFMPEG, os.path.join(str(tmp_path), "missing.mp4"),
                         os.path.join(str(tmp_path), "out.mp4"), str(tmp_path))
        assert stats.returncode != 0 and "missing.mp4" in stats.stderr


def test_module_all():
    assert set(external.__all__) <= set(dir(external))
