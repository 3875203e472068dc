"""Two-view geometry between the network heads and rendering (docs/twoview.md).

One module per step: `match` (SIFT matches), `pose` (essential matrix + degeneracy rules), `scale` (metric
scale from the network's depth), `refine` (test-time plane refinement through the renderer); `stage` runs
match -> pose -> scale for one pair with the fall-backs.
"""

from plana3r_core.twoview.pose import SOURCE_MATCHES, SOURCE_NETWORK, SOURCE_ROTATION
from plana3r_core.twoview.stage import POSE_MODES, PairGeometry, estimate_pair

__all__ = [
    "POSE_MODES",
    "SOURCE_MATCHES",
    "SOURCE_NETWORK",
    "SOURCE_ROTATION",
    "PairGeometry",
    "estimate_pair",
]
