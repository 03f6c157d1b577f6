"""A decorator for the extra ``update_*`` entry points of the streaming metric classes."""

import functools
from typing import Any, Callable, TypeVar

F = TypeVar("F", bound=Callable[..., None])


def counts_as_update(method: F) -> F:
    """Make a method that adds to a ``torchmetrics.Metric``'s states count as an ``update``.

    torchmetrics wraps ``update`` only: it clears the cached ``compute()`` result and counts the call (``compute``
    warns when nothing was counted). ``update_decoded`` / ``update_from_*`` (inputs computed once for several
    metrics, or decoded frames) add to the same states, so they must do the same.
    """

    @functools.wraps(method)
    def wrapped(self: Any, *args: Any, **kwargs: Any) -> None:
        self._computed = None
        self._update_count += 1
        method(self, *args, **kwargs)

    return wrapped  # type: ignore[return-value]
