"""Value checks that stay valid in eager mode, under ``torch.jit.script`` and under ``torch.export``.

A check such as ``if not torch.isfinite(x).all(): raise`` depends on the tensor's values, which
``torch.export`` cannot trace. While exporting, the check becomes a runtime assertion in the graph
(``aten._assert_async``: the exported program raises ``RuntimeError`` with the same message); eager and
TorchScript code raise ``ValueError`` as before.
"""

import torch
from torch import Tensor


def check_all(condition: Tensor, message: str) -> None:
    """Raise ``ValueError(message)`` unless every element of the boolean tensor ``condition`` is true."""
    if torch.jit.is_scripting():
        if not bool(condition.all()):
            raise ValueError(message)
    elif torch.compiler.is_exporting():
        torch._assert_async(condition.all(), message)
    elif not bool(condition.all()):
        raise ValueError(message)


def check_finite(values: Tensor, message: str) -> None:
    """Raise ``ValueError(message)`` if ``values`` holds NaN or an infinity (see :func:`check_all`)."""
    check_all(torch.isfinite(values), message)
