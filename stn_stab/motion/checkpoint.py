"""The shipped weights format: a small, versioned, dependency-free torch file."""

from __future__ import annotations

import itertools
import os
from typing import Any, Dict, Optional

import torch

from stn_stab.motion.localization import LocalizationNet

FORMAT = "stn_stab.localization/v1"
DEFAULT_WEIGHTS = os.path.join(os.path.dirname(__file__), "weights", "stn_default.pt")


def save_localization(net: LocalizationNet, path: str, config: Dict[str, Any],
                      metrics: Optional[Dict[str, float]] = None, half: bool = True) -> None:
    """Save ``net`` with the constructor ``config`` needed to rebuild it.

    Weights are stored in float16 by default (half the size; the accuracy loss is far below the
    network's error) and loaded back as float32.
    """
    state = {k: (v.half() if half and v.is_floating_point() else v).cpu() for k, v in net.state_dict().items()}
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = path + ".tmp"
    torch.save({"format": FORMAT, "config": dict(config), "state_dict": state, "metrics": dict(metrics or {})}, tmp)
    os.replace(tmp, path)


def load_localization(path: Optional[str] = None, map_location: str = "cpu") -> LocalizationNet:
    """Load a :class:`LocalizationNet` saved by :func:`save_localization` (the shipped one by default), in eval mode,
    its float32 tensors on ``map_location``.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a stn_stab localisation checkpoint.
    """
    path = DEFAULT_WEIGHTS if path is None else path
    if not os.path.isfile(path):
        raise FileNotFoundError(f"weights not found: {path}")
    blob = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{path} is not a {FORMAT} checkpoint")
    # built on the meta device, then given the stored tensors: no random initialisation to overwrite (about 20 ms
    # of a command-line run's start-up)
    with torch.device("meta"):
        net = LocalizationNet(**blob["config"])
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()},
                        assign=True)
    if any(t.is_meta for t in itertools.chain(net.parameters(), net.buffers())):  # a tensor outside the state dict
        raise ValueError(f"{path}: the checkpoint leaves tensors of the network unset")
    return net.eval()


def checkpoint_metrics(path: Optional[str] = None) -> Dict[str, float]:
    """The metrics recorded with a checkpoint (training provenance)."""
    path = DEFAULT_WEIGHTS if path is None else path
    return dict(torch.load(path, map_location="cpu", weights_only=True).get("metrics", {}))
