"""``python -m stn_stab`` / ``stn-stab``: the command dispatcher, and one real subprocess run."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

import stn_stab
from stn_stab.__main__ import console_main, main

REPO = Path(__file__).resolve().parents[2]


class TestMain:
    def test_no_command_is_a_usage_error(self, capsys):
        with pytest.raises(SystemExit) as exit_info:
            main([])
        assert exit_info.value.code == 2
        assert "stabilize" in capsys.readouterr().err

    def test_help_lists_the_commands(self, capsys):
        with pytest.raises(SystemExit) as exit_info:
            main(["--help"])
        assert exit_info.value.code == 0
        out = capsys.readouterr().out
        assert all(name in out for name in ("stabilize", "export", "demo"))

    def test_version(self, capsys):
        with pytest.raises(SystemExit) as exit_info:
            main(["--version"])
        assert exit_info.value.code == 0
        assert capsys.readouterr().out.strip() == f"stn-stab {stn_stab.__version__}"

    def test_stabilize_help_names_the_options(self, capsys):
        with pytest.raises(SystemExit):
            main(["stabilize", "--help"])
        out = capsys.readouterr().out
        for option in ("--output", "--method", "--filter", "--crop", "--device", "--transforms", "--plot",
                       "--quiet"):
            assert option in out

    def test_dispatches_to_stabilize(self, tmp_path, helpers):
        result = helpers.run_main(["stabilize", str(tmp_path / "nope.mp4"), "-o", str(tmp_path / "o.mp4")])
        helpers.assert_one_line_error(result, "nope.mp4: no such file")

    def test_dispatches_to_demo(self, tmp_path, helpers):
        result = helpers.run_main(["demo", "--out-dir", str(tmp_path), "--size", "big"])
        helpers.assert_one_line_error(result, "--size must be WxH")

    def test_command_modules_run_alone(self, tmp_path, capsys):
        from stn_stab.cli import demo, stabilize

        assert stabilize.main([str(tmp_path / "nope.mp4"), "-o", str(tmp_path / "o.mp4")]) == 2
        assert demo.main(["--out-dir", str(tmp_path / "d"), "--frames", "0"]) == 2
        lines = capsys.readouterr().err.splitlines()
        assert lines == [f"stn-stab: error: {tmp_path / 'nope.mp4'}: no such file",
                         "stn-stab: error: --frames must be >= 2, got 0"]

    def test_console_script_entry_point(self):
        tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
        with open(REPO / "pyproject.toml", "rb") as handle:
            scripts = tomllib.load(handle)["project"]["scripts"]
        module_name, _, attr = scripts["stn-stab"].partition(":")
        assert module_name == "stn_stab.__main__"
        assert getattr(sys.modules[module_name], attr) is console_main


class TestSubprocess:
    def test_bad_input_gives_one_line_and_exit_2(self, garbage_mp4, tmp_path, helpers):
        output = tmp_path / "out.mp4"
        digest = helpers.sha256(garbage_mp4)
        env = helpers.subprocess_env(OMP_NUM_THREADS="1")
        proc = subprocess.run([sys.executable, "-m", "stn_stab", "stabilize", garbage_mp4, "-o", str(output)],
                              capture_output=True, text=True, timeout=120, env=env, cwd=str(tmp_path))
        assert proc.returncode == 2
        assert proc.stderr.count("\n") == 1 and proc.stderr.endswith("\n"), proc.stderr
        assert proc.stderr.startswith(f"stn-stab: error: {garbage_mp4}: not a video file"), proc.stderr
        assert proc.stdout == ""
        assert os.listdir(tmp_path) == []
        assert helpers.sha256(garbage_mp4) == digest

    def test_success_keeps_the_output_and_the_summary(self, plain_mp4, tmp_path, helpers):
        # the process ends with os._exit after main(): the video and the summary line must be complete by then
        output = tmp_path / "out.mp4"
        env = helpers.subprocess_env(OMP_NUM_THREADS="1")
        proc = subprocess.run([sys.executable, "-m", "stn_stab", "stabilize", plain_mp4.path, "-o", str(output)],
                              capture_output=True, text=True, timeout=300, env=env, cwd=str(tmp_path))
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.startswith(f"{output}: 10 frames, 96x72 -> ") and proc.stdout.endswith("\n")
        assert os.listdir(tmp_path) == ["out.mp4"]
        assert len(helpers.decoded_pts(str(output))) == 10


class TestConsoleMain:
    def test_tunes_the_process_before_main(self, monkeypatch):
        import stn_stab.__main__ as entry

        calls = []
        monkeypatch.setattr(entry, "tune_command_line_process", lambda: calls.append("tune"))
        monkeypatch.setattr(entry, "main", lambda: calls.append("main") or 3)
        # the real atexit callbacks must not run inside pytest: torch's would unregister its operators
        monkeypatch.setattr(entry.atexit, "_run_exitfuncs", lambda: calls.append("atexit"))

        def fake_exit(code):
            raise SystemExit(code)

        monkeypatch.setattr(entry.os, "_exit", fake_exit)
        with pytest.raises(SystemExit) as exit_info:
            entry.console_main()
        assert exit_info.value.code == 3
        assert calls == ["tune", "main", "atexit"]
