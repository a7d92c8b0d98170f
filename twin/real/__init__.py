"""Drivers and wire protocols of the real rig: Tac3D tactile sensors (UDP), the Robotiq 2F-85 URCap socket
protocol (TCP 63352), and emulators of both for tests and for plugging the PyBullet twin behind the real wire.

Nothing heavy is imported here; the vendor SDK (``PyTac3D``) and ``ur_rtde`` are imported lazily inside
the functions that need them. Import the submodules directly::

    from twin.real.tac3d_protocol import Tac3DReassembler, encode_tac3d_frame
    from twin.real.tac3d_receiver import Tac3DReceiver
    from twin.real.robotiq_client import RobotiqClient
"""

from __future__ import annotations
