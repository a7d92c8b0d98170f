"""Files shipped inside the package (URDFs, schemas, scenarios), found through ``importlib.resources`` so
they load the same from a checkout, an editable install or a wheel installed anywhere."""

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
    path = Path(str(files("twin") / "urdf" / name))
    if not path.is_file():
        raise FileNotFoundError(f"the packaged URDF {name} is missing at {path} (a broken install?)")
    return path
