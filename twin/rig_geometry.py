"""The gripper's pad frames in the tool frame, shared by the twin, the dashboard and the Foxglove channels.

The tool frame is the TCP's: the pads' centre, z along the approach. The fingers open along its y axis,
the left pad at +y. Each pad's frame has z pointing at the object and x along the approach.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["PAD_FRAMES", "R_TOOL_PAD", "pad_in_tool"]

PAD_FRAMES = ("pad_left", "pad_right")
#: per pad (left, right), the rotation tool <- pad (columns: the pad's x, y, z in the tool frame)
R_TOOL_PAD = np.array(
    [
        [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]],  # left: z = -y_tool, x = z_tool
        [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]],  # right: z = +y_tool, x = z_tool
    ]
)
R_TOOL_PAD.setflags(write=False)


def pad_in_tool(side: int, width_mm: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(translation [m], rotation) of pad ``side`` (0 left, 1 right) in the tool frame at opening
    ``width_mm``."""
    sign = 1.0 if side == 0 else -1.0
    return np.array([0.0, sign * float(width_mm) * 0.5e-3, 0.0]), R_TOOL_PAD[side].copy()
