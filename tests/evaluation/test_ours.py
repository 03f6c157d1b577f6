import math
import os

from stn_stab.evaluation.ours import ours_command, run_ours, thread_env
from stn_stab.io import probe_video


class TestOursCommand:
    def test_arguments(self):
        assert ours_command("homography-filter", "a.mp4", "b.mp4") == [
            "stabilize", "a.mp4", "-o", "b.mp4", "--method", "homography-filter", "--quiet", "-y"]

    def test_thread_env(self):
        env = thread_env(3)
        assert env["OMP_NUM_THREADS"] == "3" and env["MKL_NUM_THREADS"] == "3"
        import stn_stab

        package_parent = os.path.dirname(os.path.dirname(os.path.abspath(stn_stab.__file__)))
        assert package_parent in env["PYTHONPATH"].split(os.pathsep)


class TestRunOurs:
    def test_in_process(self, tiny_dataset, tmp_path):
        inp = os.path.join(tiny_dataset, "00000", "unstable.mp4")
        out = os.path.join(str(tmp_path), "out.mp4")
        stats = run_ours("translation-filter", inp, out, in_process=True)
        assert stats.returncode == 0, stats.stderr
        assert math.isnan(stats.peak_rss_mb)
        source, info = probe_video(inp), probe_video(out)
        assert info.num_frames == source.num_frames
        assert info.width < source.width and info.height < source.height  # the 10 % border crop

    def test_subprocess_measures_memory(self, tiny_dataset, tmp_path):
        inp = os.path.join(tiny_dataset, "00000", "unstable.mp4")
        out = os.path.join(str(tmp_path), "out.mp4")
        stats = run_ours("translation-filter", inp, out, threads=1)
        assert stats.returncode == 0, stats.stderr
        assert 50 < stats.peak_rss_mb < 4000  # torch alone is well above 50 MB
        assert os.path.isfile(out)

    def test_failure_is_one_line(self, tmp_path):
        stats = run_ours("translation-filter", os.path.join(str(tmp_path), "missing.mp4"),
                         os.path.join(str(tmp_path), "out.mp4"), in_process=True)
        assert stats.returncode == 2
        lines = stats.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("stn-stab: error:")
