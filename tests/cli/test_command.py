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


class TestStopSignals:
    """SIGTERM / SIGHUP unwind the command like Ctrl-C, so that its cleanup runs (a killed process leaves its
    temporary files behind)."""

    @pytest.mark.parametrize("name, code", [("SIGTERM", 143), ("SIGHUP", 129)])
    def test_a_stop_signal_unwinds_the_action(self, capsys, name, code):
        import os
        import signal
        import time

        cleaned = []

        def action():
            try:
                os.kill(os.getpid(), getattr(signal, name))
                time.sleep(5.0)  # the handler interrupts this
                return "finished"
            finally:
                cleaned.append(True)

        assert run_reporting_errors(action, (ValueError,), False, "stopped") == (None, code)
        assert cleaned == [True]
        assert capsys.readouterr().err == f"stn-stab: {name} received, stopped\n"

    def test_the_handlers_are_restored(self):
        import signal

        before = signal.getsignal(signal.SIGTERM)
        during = []
        run_reporting_errors(lambda: during.append(signal.getsignal(signal.SIGTERM)), (ValueError,), False, "stopped")
        assert during[0] is not before and signal.getsignal(signal.SIGTERM) is before

    def test_not_caught_as_an_exception(self):
        from stn_stab.cli._command import Terminated

        assert not issubclass(Terminated, Exception)  # no `except Exception` on the way swallows it

    def test_outside_the_main_thread_nothing_is_installed(self):
        import signal
        import threading

        before = signal.getsignal(signal.SIGTERM)
        seen = []
        worker = threading.Thread(target=lambda: seen.append(run_reporting_errors(
            lambda: signal.getsignal(signal.SIGTERM), (ValueError,), False, "stopped")))
        worker.start()
        worker.join(10.0)
        assert seen == [(before, 0)]
