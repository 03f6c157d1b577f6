"""``stn-stab stabilize``'s reliability flags: -y / -n, --strict, --cutoff-hz / --window-s, and a second stop
signal while the command unwinds (docs/reliability.md)."""

import argparse
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from stn_stab.cli.stabilize import add_arguments, options_from_args


def _options(*argv):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return options_from_args(parser.parse_args(["in.mp4", "-o", "out.mp4", *argv]))


class TestOptionsFromArgs:
    @pytest.mark.parametrize("argv, overwrite", [((), False), (("-y",), True), (("--overwrite",), True),
                                                 (("-n",), False), (("--no-overwrite",), False)])
    def test_overwrite(self, argv, overwrite):
        assert _options(*argv).overwrite is overwrite

    def test_overwrite_flags_exclude_each_other(self, capsys):
        with pytest.raises(SystemExit):
            _options("-y", "-n")
        assert "not allowed with argument" in capsys.readouterr().err

    def test_strict(self):
        assert _options().strict is False and _options("--strict").strict is True

    def test_smoothing_units(self):
        assert _options("--cutoff-hz", "1.5").cutoff_hz == 1.5
        assert _options("--window-s", "0.8").window_s == 0.8
        assert _options().cutoff_hz is None and _options().window_s is None

    @pytest.mark.parametrize("argv", [("--level", "60", "--cutoff-hz", "1"), ("--level", "60", "--window-s", "1"),
                                      ("--cutoff-hz", "1", "--window-s", "1")])
    def test_units_exclude_the_level(self, argv, capsys):
        with pytest.raises(SystemExit):
            _options(*argv)
        assert "not allowed with argument" in capsys.readouterr().err


class TestOverwritePolicy:
    """As ffmpeg: an existing output is an error without -y, and -n never replaces it."""

    @pytest.mark.parametrize("flags", [(), ("-n",)])
    def test_existing_output_refused(self, plain_mp4, tmp_path, helpers, flags):
        out = tmp_path / "out.mp4"
        out.write_bytes(b"keep")
        result = helpers.run_stabilize(plain_mp4.path, str(out), "--method", "translation-filter", *flags)
        helpers.assert_one_line_error(result, "exists already; use -y/--overwrite to replace it")
        assert out.read_bytes() == b"keep"

    def test_replaced_with_y(self, plain_mp4, tmp_path, helpers):
        out = tmp_path / "out.mp4"
        out.write_bytes(b"old")
        result = helpers.run_stabilize(plain_mp4.path, str(out), "--method", "translation-filter", "-y")
        assert result.code == 0, result.err
        assert len(helpers.decoded_pts(str(out))) == plain_mp4.num_frames

    def test_many_files_follow_the_rule(self, plain_mp4, tmp_path, helpers):
        import shutil

        inputs = tmp_path / "in"
        inputs.mkdir()
        for name in ("a.mp4", "b.mp4"):
            shutil.copy(plain_mp4.path, inputs / name)
        out_dir = tmp_path / "out"
        out_dir.mkdir()
        (out_dir / "a.mp4").write_bytes(b"keep")
        argv = ["stabilize", str(inputs), "-o", str(out_dir), "--method", "translation-filter", "--quiet"]
        result = helpers.run_main(argv)
        assert result.code == 2 and (out_dir / "a.mp4").read_bytes() == b"keep"
        assert "a.mp4: exists already; use -y/--overwrite to replace it" in result.err
        assert (out_dir / "b.mp4").stat().st_size > 0
        assert helpers.run_main(argv + ["--skip-existing"]).code == 0
        assert helpers.run_main(argv + ["-y"]).code == 0
        assert len(helpers.decoded_pts(str(out_dir / "a.mp4"))) == plain_mp4.num_frames


class TestStrict:
    def test_damage_is_exit_2(self, faststart_mp4, tmp_path, helpers):
        import av
        import numpy as np

        data = bytearray(open(faststart_mp4.path, "rb").read())
        with av.open(faststart_mp4.path) as container:
            packets = [(p.pos, p.size) for p in container.demux(container.streams.video[0]) if p.size > 0]
        pos, size = packets[len(packets) // 2]
        data[pos:pos + size] = np.random.default_rng(0).integers(0, 256, size, dtype=np.uint8).tobytes()
        damaged = tmp_path / "damaged.mp4"
        damaged.write_bytes(bytes(data))
        out = str(tmp_path / "out.mp4")
        lenient = helpers.run_stabilize(str(damaged), out, "--method", "translation-filter", quiet=False)
        assert lenient.code == 0 and "damaged video packet" in lenient.err, lenient.err
        # the decode report reaches the summary line (from the decoding process where it is one)
        assert "1 damaged packet(s) skipped" in lenient.out, lenient.out
        os.remove(out)
        strict = helpers.run_stabilize(str(damaged), out, "--method", "translation-filter", "--strict")
        helpers.assert_one_line_error(strict, "(strict)")
        assert not os.path.exists(out)


_SECOND_SIGNAL_SCRIPT = textwrap.dedent("""
    import sys, time
    from stn_stab.cli._command import run_reporting_errors

    def action():
        try:
            print("ready", flush=True)
            time.sleep(30)  # the first signal interrupts this
        finally:
            print("cleaning", flush=True)
            time.sleep(1.0)  # the second signal comes while the command cleans up
            print("cleaned", flush=True)

    result, code = run_reporting_errors(action, (ValueError,), False, "interrupted")
    print("exit", code, flush=True)
    sys.exit(code)
""")


class TestSecondSignal:
    """A second SIGINT / SIGTERM while the command unwinds from the first is ignored: the clean-up finishes and
    the command exits with the first signal's code, with no traceback."""

    @pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
    def test_second_signal_during_clean_up(self, signum, code):
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
        child = subprocess.Popen([sys.executable, "-c", _SECOND_SIGNAL_SCRIPT], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, env=env)
        try:
            assert child.stdout.readline().strip() == "ready"
            child.send_signal(signum)
            assert child.stdout.readline().strip() == "cleaning"
            time.sleep(0.02)
            child.send_signal(signum)
            out, err = child.communicate(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        assert out == f"cleaned\nexit {code}\n" and child.returncode == code
        assert "Traceback" not in err and err.count("stn-stab:") == 1, err
