"""The names of the thesis's stabilisers and path filters (torch-free: the command line's choices).

:mod:`stn_stab.systems` builds them.
"""

from typing import Dict, List

#: method name -> one-line description
METHODS: Dict[str, str] = {
    "homography-ma": "Ch. 5 output i: mean of the homographies to the previous n frames, scale clamp, warp",
    "homography-ma-dual": "Ch. 5 output ii: mean of the n and n/2 means, scale clamp, warp",
    "translation-ewma": "Ch. 6 output i: EWMA of the translations to the previous n frames, integer shift",
    "translation-ewma-dual": "Ch. 6 output ii: mean of the n and n/2 EWMAs, integer shift",
    "homography-filter": "Ch. 7: low-pass every homography parameter of the accumulated path, warp",
    "translation-filter": "Ch. 7: low-pass the accumulated x/y translation, integer shift",
    "similarity-filter": "Ch. 7 filters on a similarity path (scale, rotation, x, y): no shear, warp",
    "translation-mvi": "Eq. 2.2 motion-vector integration with damping, integer shift",
    "translation-l1": "L1-optimal x/y path inside the crop budget (Grundmann et al. 2011), integer shift",
    "similarity-l1": "L1-optimal similarity path inside the crop budget (Grundmann et al. 2011), warp",
}
#: the L1-optimal systems (stn_stab.planning.l1_optimal): offline, eager only (not scriptable or exportable)
L1_METHODS: List[str] = ["translation-l1", "similarity-l1"]
FILTERS: List[str] = ["butterworth", "gaussian", "kalman", "fft", "moving_average", "ewma"]
#: the system the CLI uses when no --method is given (chosen by measurement: docs/benchmarks.md)
DEFAULT_METHOD = "homography-filter"
#: how the Ch. 5/6 systems get the motion to the previous n frames (see build_stabilizer): "chained" composes
#: the keyframe-anchored lag-1 motion, with the quality of "direct" (the thesis: the network on all n pairs) on
#: our dataset (SSIM 0.535 / 0.536, 0.524 / 0.529) at 1/n of its motion work (docs/benchmarks.md)
LAG_MOTIONS: List[str] = ["direct", "chained"]
DEFAULT_LAG_MOTION = "chained"
#: frames between the keyframes that lag-1 motion is estimated against (1: frame to frame; see
#: stn_stab.motion.keyframes and docs/benchmarks.md, "Keyframe-anchored motion")
DEFAULT_KEYFRAME_INTERVAL = 10
