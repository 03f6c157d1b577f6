"""What every command shares: exit codes, and turning exceptions and warnings into one-line messages."""

import argparse
import contextlib
import signal
import sys
import threading
import warnings
from typing import Callable, Dict, Iterator, Optional, Tuple, Type, TypeVar

from stn_stab.pipeline.errors import one_line

__all__ = ["EXIT_BAD_INPUT", "EXIT_INTERNAL", "EXIT_INTERRUPTED", "EXIT_OK", "STOP_SIGNALS", "Terminated", "one_line",
           "run_reporting_errors", "stop_signals_raise"]

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130

#: signals that stop a command as Ctrl-C does (cleaning up its temporary files) instead of killing it outright
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))

T = TypeVar("T")


class Terminated(BaseException):
    """A stop signal (SIGTERM, SIGHUP), raised in the main thread: like KeyboardInterrupt, it unwinds the command,
    so that its temporary output files are deleted (a killed process would leave them behind).

    A BaseException, so that no ``except Exception`` on the way swallows it.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


#: every signal that stops a command: Ctrl-C's and the :data:`STOP_SIGNALS`
_ALL_STOP_SIGNALS = (signal.SIGINT, *STOP_SIGNALS)


def add_smoothing_strength(parser: argparse.ArgumentParser, level_help: Optional[str] = None) -> None:
    """The path filter's strength: the thesis's ``--level``, or ``--cutoff-hz`` / ``--window-s`` in human units
    (one of the three; :func:`stn_stab.smoothing.units.level_from_units`)."""
    strength = parser.add_mutually_exclusive_group()
    strength.add_argument("--level", type=float, default=None, help=level_help)
    strength.add_argument("--cutoff-hz", type=float, default=None, metavar="HZ",
                          help="remove camera motion faster than HZ; butterworth/fft/gaussian (instead of --level)")
    strength.add_argument("--window-s", type=float, default=None, metavar="S",
                          help="smoothing window in seconds; moving_average/ewma/kalman time constant/gaussian sigma "
                               "(instead of --level)")


@contextlib.contextmanager
def stop_signals_raise() -> Iterator[None]:
    """Within the block, :data:`STOP_SIGNALS` raise :class:`Terminated` and SIGINT raises ``KeyboardInterrupt``
    (main thread only; elsewhere a no-op). Once one of them has been taken, every further SIGINT or stop signal
    is ignored until the block ends: the first is already unwinding the command (deleting its temporary files,
    printing its message), and a second exception raised in the middle of that would interrupt the clean-up or
    print a traceback. The previous handlers are restored at the end.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def ignore_the_rest() -> None:
        for sig in _ALL_STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)

    def raise_terminated(signum: int, frame: object) -> None:
        ignore_the_rest()
        raise Terminated(signum)

    def raise_interrupt(signum: int, frame: object) -> None:
        ignore_the_rest()
        raise KeyboardInterrupt

    previous: Dict[int, object] = {sig: signal.signal(sig, raise_terminated) for sig in STOP_SIGNALS}
    sigint = signal.getsignal(signal.SIGINT)
    if sigint is signal.default_int_handler:  # an embedding program's own handler is left alone
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, raise_interrupt)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run_reporting_errors(action: Callable[[], T], user_errors: Tuple[Type[BaseException], ...], debug: bool,
                         interrupted: str) -> Tuple[Optional[T], int]:
    """Run ``action()``; report what went wrong as one ``stn-stab: ...`` line on stderr, never a traceback.

    Args:
        action: the command's work.
        user_errors: exceptions that mean bad input or arguments (exit code 2).
        debug: re-raise internal errors (anything else) instead of reporting them.
        interrupted: what to say after Ctrl-C, e.g. ``"interrupted; no output written"``.

    Returns:
        ``(result, 0)`` on success, after printing each distinct warning once; ``(None, code)`` on failure,
        with code 2 (bad input), 130 (interrupted), 128 + the signal's number (stopped by SIGTERM: 143, or
        SIGHUP: 129) or 1 (internal error). A failure prints only its error: the warnings that led to it would
        only distract.
    """
    with warnings.catch_warnings(record=True) as caught, stop_signals_raise():
        warnings.simplefilter("always", RuntimeWarning)  # every run reports its own, even in one process
        try:
            result = action()
        except user_errors as err:
            message, code = f"stn-stab: error: {one_line(err)}", EXIT_BAD_INPUT
        except KeyboardInterrupt:
            message, code = f"stn-stab: {interrupted}", EXIT_INTERRUPTED
        except Terminated as stop:
            message, code = f"stn-stab: {stop} received, {interrupted}", 128 + stop.signum
        except Exception as err:
            if debug:
                raise
            message = (f"stn-stab: internal error: {type(err).__name__}: {one_line(err)} "
                       "(rerun with --debug for the traceback)")
            code = EXIT_INTERNAL
        else:
            for text in dict.fromkeys(one_line(w.message) for w in caught):
                print(f"stn-stab: warning: {text}", file=sys.stderr)
            return result, EXIT_OK
        print(message, file=sys.stderr)  # still within the block: a further signal is ignored while it prints
    return None, code
