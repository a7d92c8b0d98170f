"""The build's one custom step: the robot description lives in ``urdf/`` at the top of the tree (beside
``controllers/``, ``twin/``, ``tests/``), and the wheel ships it inside the package as ``twin/urdf/`` so
that an installed package finds it (``twin.resources.urdf_path``). Everything else is in pyproject.toml."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

URDF_DIR = Path(__file__).resolve().parent / "urdf"


class BuildPyWithUrdf(build_py):
    def run(self) -> None:
        super().run()
        target = Path(self.build_lib) / "twin" / "urdf"
        target.mkdir(parents=True, exist_ok=True)
        for f in sorted(URDF_DIR.glob("*.urdf")):
            shutil.copy2(f, target / f.name)


setup(cmdclass={"build_py": BuildPyWithUrdf})
