"""Frame synthesis: warp or translate the frames by the smoothed motion, clamp the scale, crop the borders."""

from stn_stab.synthesis.crop import BorderCrop, border_crop, crop_size
from stn_stab.synthesis.homography_warp import HomographyWarp, homography_warp
from stn_stab.synthesis.integer_translate import IntegerTranslate, integer_translate
from stn_stab.synthesis.scale_clamp import ScaleClamp, scale_clamp

__all__ = [
    "BorderCrop",
    "HomographyWarp",
    "IntegerTranslate",
    "ScaleClamp",
    "border_crop",
    "crop_size",
    "homography_warp",
    "integer_translate",
    "scale_clamp",
]
