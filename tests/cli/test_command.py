import warnings

import pytest

from stn_stab.cli._command import one_line, run_reporting_errors


def warn_twice_then(value):
    def action():
        warnings.warn("frame rate\n  assumed", RuntimeWarning, stacklevel=1)
        warnings.warn("frame rate assumed", RuntimeWarning, stacklevel=1)
        return value
    return action


def raises(err):
    def action():
        warnings.warn("should not be shown", RuntimeWarning, stacklevel=1)
        raise err
    return action


class TestOneLine:
    def test_joins_lines_and_names_empty_errors(self):
        assert one_line(ValueError("a\n  b")) == "a b"
        assert one_line(KeyError()) == "KeyError"


class TestRunReportingErrors:
    def test_success_prints_each_warning_once(self, capsys):
        assert run_reporting_errors(warn_twice_then(7), (ValueError,), False, "stopped") == (7, 0)
        assert capsys.readouterr().err == "stn-stab: warning: frame rate assumed\n"

    @pytest.mark.parametrize("err, code, text", [
        (ValueError("bad\ninput"), 2, "stn-stab: error: bad input\n"),
        (KeyboardInterrupt(), 130, "stn-stab: stopped\n"),
        (RuntimeError("boom"), 1, "stn-stab: internal error: RuntimeError: boom (rerun with --debug for the "
                                  "traceback)\n"),
    ])
    def test_failures_are_one_line(self, capsys, err, code, text):
        assert run_reporting_errors(raises(err), (ValueError,), False, "stopped") == (None, code)
        assert capsys.readouterr().err == text

    def test_debug_reraises_internal_errors(self):
        with pytest.raises(RuntimeError, match="boom"):
            run_reporting_errors(raises(RuntimeError("boom")), (ValueError,), True, "stopped")
