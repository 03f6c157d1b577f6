"""stn_stab: video stabilisation with a Spatial Transformer Network (PyTorch + Kornia)."""

__version__ = "0.1.0"
