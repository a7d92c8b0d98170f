"""Files shipped with the package (URDFs, schemas, scenarios), found the same from a checkout, an editable
install or a wheel installed anywhere.

The robot description is ``urdf/`` at the top of the tree, beside ``twin/``: a checkout (and an
editable install of it) reads it there; a wheel carries it inside the package as ``twin/urdf/``
(setup.py copies it at build time), found through ``importlib.resources``."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["URDF_NAMES", "urdf_path"]

#: the URDFs the twin and the dashboard load
URDF_NAMES = ("ur5e.urdf", "gripper_2f85_tac3d.urdf", "table.urdf")


def urdf_path(name: str) -> Path:
    """The file system path of the packaged URDF ``name`` (PyBullet and yourdfpy read files, and a URDF
    refers to its meshes by relative path, so the package must be installed unzipped, as pip does)."""
    if name not in URDF_NAMES:
        raise ValueError(f"no packaged URDF {name!r}; there are {', '.join(URDF_NAMES)}")
    checkout = Path(__file__).resolve().parent.parent / "urdf" / name
    path = checkout if checkout.is_file() else Path(str(files("twin") / "urdf" / name))
    if not path.is_file():
        raise FileNotFoundError(f"the packaged URDF {name} is missing at {path} (a broken install?)")
    return path
