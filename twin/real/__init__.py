"""Drivers and wire protocols of the real rig: Tac3D tactile sensors (UDP), the Robotiq 2F-85 URCap socket
protocol (TCP 63352), the UR5e through ur_rtde, and the real backend that composes them. The emulators
that serve the twin on these wires live in :mod:`twin.emulators`.

Nothing heavy is imported here; the vendor SDK (``PyTac3D``) and ``ur_rtde`` are imported lazily inside
the functions that need them. Import the submodules directly::

    from twin.real.tac3d_protocol import Tac3DReassembler, encode_tac3d_frame
    from twin.real.tac3d_receiver import Tac3DReceiver
    from twin.real.robotiq_client import RobotiqClient
"""

from __future__ import annotations
