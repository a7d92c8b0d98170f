"""The gentle-grasp system around the pure controllers: backends (PyBullet twin, real rig),
the closed-loop runner, scenarios, dashboard and CLI.

Only :mod:`twin.sim` imports pybullet; drivers in :mod:`twin.real` import their SDKs lazily.
"""

from __future__ import annotations
