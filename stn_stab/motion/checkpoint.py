"""The shipped weights format: a small, versioned, dependency-free torch file; Lightning ``.ckpt`` files too."""

from __future__ import annotations

import itertools
import os
from typing import Any, Dict, Optional, Tuple

import torch

from stn_stab.motion.localization import LocalizationNet

FORMAT = "stn_stab.localization/v1"
DEFAULT_WEIGHTS = os.path.join(os.path.dirname(__file__), "weights", "stn_default.pt")
#: key under which a training checkpoint (``.ckpt``) records the network's constructor config
CKPT_CONFIG_KEY = "stn_stab_localization"
#: prefix of the network's entries in a training checkpoint's ``state_dict`` (``AlignmentModule.net``)
CKPT_PREFIX = "net."


def localization_config(net: LocalizationNet) -> Dict[str, Any]:
    """The constructor arguments that rebuild ``net``'s layout (what :func:`save_localization` stores)."""
    return {"parameterization": net.parameterization, "output_scale": net.output_scale,
            "widths": [m[0].out_channels for m in net.features[::2]],
            "hidden": net.head[1].out_features}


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
    """Load a :class:`LocalizationNet` (the shipped one by default), in eval mode, its float32 tensors on
    ``map_location``, from either

    - a file of :func:`save_localization` (the shipped weights, ``ExportWeights``' export), or
    - a Lightning training checkpoint (``.ckpt``) of ``lightning_modules.alignment.AlignmentModule``: its
      ``net.*`` weights, rebuilt from the config the module records in it (:data:`CKPT_CONFIG_KEY`). A ``.ckpt``
      holds pickled training state (hyper-parameters, loop and callback states), so it is unpickled in full:
      load only checkpoints you trust.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is neither.
    """
    path = DEFAULT_WEIGHTS if path is None else path
    if not os.path.isfile(path):
        raise FileNotFoundError(f"weights not found: {path}")
    if path.endswith(".ckpt"):
        config, state = _from_training_checkpoint(path, map_location)
    else:
        blob = torch.load(path, map_location=map_location, weights_only=True)
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            raise ValueError(f"{path} is not a {FORMAT} checkpoint")
        config, state = blob["config"], blob["state_dict"]
    # built on the meta device, then given the stored tensors: no random initialisation to overwrite (it would
    # only add to a command-line run's start-up)
    with torch.device("meta"):
        net = LocalizationNet(**config)
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()},
                        assign=True)
    if any(t.is_meta for t in itertools.chain(net.parameters(), net.buffers())):  # a tensor outside the state dict
        raise ValueError(f"{path}: the checkpoint leaves tensors of the network unset")
    return net.eval()


def _from_training_checkpoint(path: str, map_location: str) -> Tuple[Dict[str, Any], Dict[str, torch.Tensor]]:
    blob = torch.load(path, map_location=map_location, weights_only=False)
    if not isinstance(blob, dict) or CKPT_CONFIG_KEY not in blob or "state_dict" not in blob:
        raise ValueError(f"{path} is not a training checkpoint of AlignmentModule (no {CKPT_CONFIG_KEY!r} entry)")
    state = {k[len(CKPT_PREFIX):]: v for k, v in blob["state_dict"].items() if k.startswith(CKPT_PREFIX)}
    return dict(blob[CKPT_CONFIG_KEY]["config"]), state


def checkpoint_metrics(path: Optional[str] = None) -> Dict[str, float]:
    """The metrics recorded with a checkpoint (training provenance)."""
    path = DEFAULT_WEIGHTS if path is None else path
    return dict(torch.load(path, map_location="cpu", weights_only=True).get("metrics", {}))
