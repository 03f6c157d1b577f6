"""The pipeline's error type and one-line messages (torch-free)."""

__all__ = ["StabilizeError", "one_line"]


class StabilizeError(Exception):
    """Bad options or an input that cannot be stabilised: a user-facing error (the command line prints it as
    one line and exits with code 2)."""


def one_line(err: object) -> str:
    """The message of an exception or warning on one line (its type name when it has none)."""
    text = " ".join(str(err).split())
    return text if text else type(err).__name__
