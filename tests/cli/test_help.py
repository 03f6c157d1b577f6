"""Fast help: building the command line's parsers loads no torch, and the constants the parsers show are the
library's."""

import subprocess
import sys


class TestFastHelp:
    def test_help_loads_no_torch(self):
        # every parser the command line can build, then: torch is not loaded
        code = ("import contextlib, io, sys\n"
                "from stn_stab.__main__ import COMMANDS, main\n"
                "for argv in [['--help'], ['--version'], *[[c, '--help'] for c in COMMANDS]]:\n"
                "    with contextlib.redirect_stdout(io.StringIO()) as out:\n"
                "        try:\n"
                "            main(argv)\n"
                "        except SystemExit as stop:\n"
                "            assert stop.code == 0, (argv, stop.code)\n"
                "    assert 'usage' in out.getvalue() or 'stn-stab 0' in out.getvalue(), argv\n"
                "heavy = sorted(m for m in ('torch', 'kornia', 'lightning', 'torchmetrics', 'matplotlib') "
                "if m in sys.modules)\n"
                "print(heavy)\n"
                "sys.exit(1 if heavy else 0)\n")
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stdout + result.stderr

    def test_python_m_help(self):
        result = subprocess.run([sys.executable, "-X", "importtime", "-m", "stn_stab", "--help"],
                                capture_output=True, text=True, timeout=300)
        assert result.returncode == 0 and "stabilize" in result.stdout and "select-filter" in result.stdout
        imported = {line.split("|")[-1].strip() for line in result.stderr.splitlines() if "|" in line}
        assert "torch" not in imported and "stn_stab.cli.stabilize" not in imported


class TestParserConstants:
    """The parsers' copies of library constants (kept in the CLI so that --help imports no torch)."""

    def test_make_dataset(self):
        from stn_stab.cli import make_dataset
        from stn_stab.data.dataset import PROCEDURAL_PATTERN

        assert make_dataset.PROCEDURAL_PATTERN == PROCEDURAL_PATTERN

    def test_shake_profiles(self):
        from stn_stab.cli import make_dataset
        from stn_stab.data.shake_profiles import SHAKE_PROFILES

        assert list(make_dataset.SHAKE_PROFILES) == list(SHAKE_PROFILES)

    def test_evaluate(self):
        from stn_stab.cli import evaluate
        from stn_stab.evaluation.runner import DEFAULT_METHODS

        assert evaluate.DEFAULT_METHODS == DEFAULT_METHODS

    def test_select_filter(self):
        from stn_stab.cli import select_filter
        from stn_stab.selection.auto_select import DEFAULT_ALPHA
        from stn_stab.selection.candidates import SELECTION_SYSTEMS
        from stn_stab.selection.sweep import SSIM_MODES

        assert select_filter.SELECTION_SYSTEMS == SELECTION_SYSTEMS
        assert select_filter.DEFAULT_ALPHA == DEFAULT_ALPHA and select_filter.SSIM_MODES == SSIM_MODES

    def test_stabilize(self):
        from stn_stab import motion_input
        from stn_stab.cli import stabilize

        assert stabilize.MOTION_BATCH_FRAMES == motion_input.MOTION_BATCH_FRAMES
