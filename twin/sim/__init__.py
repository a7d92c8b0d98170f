"""The PyBullet digital twin: the only package that imports pybullet.

* :mod:`twin.sim.patch` -- the soft tactile patch model (pure numpy, testable without pybullet);
* :mod:`twin.sim.kinematics` -- the TCP trajectory generator (moveL/servoL/speedL/stop) and the
  gripper's position servo (pure python);
* :mod:`twin.sim.world` -- the PyBullet scene (table, object, UR5e, gripper);
* :mod:`twin.sim.backend` -- :class:`SimBackend`, registered as ``"sim"``.
"""

from __future__ import annotations
