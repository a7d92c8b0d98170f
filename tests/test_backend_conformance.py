"""Every registered backend against one conformance check (``twin.backend_check``): lifecycle
refusals, the Observation's shape (Tac3D frame keys, register ranges), writes while active, an
idempotent close. A backend registered without a case here fails the first test."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from twin.backend import Backend, make_backend, registered_backends
from twin.backend_check import check_backend
from twin.cli import main

Case = Callable[[Path], Iterator[tuple[Backend, dict[str, Any]]]]


def _sim(tmp: Path) -> Iterator[tuple[Backend, dict[str, Any]]]:
    yield make_backend("sim"), {"object": "cup"}


def _replay(tmp: Path) -> Iterator[tuple[Backend, dict[str, Any]]]:
    path = tmp / "run.mcap"
    args = ["--scenario", "pick_cup", "--fast", "--headless", "--duration", "1", "--record", str(path)]
    assert main(["run", *args]) == 0
    yield make_backend("replay"), {"path": str(path)}


def _emulated(name: str) -> Case:
    """``real`` through the Python arm adapters; ``hil`` with every device on its wire (the arm over RTDE
    with ur_rtde, where it is installed)."""

    def case(tmp: Path) -> Iterator[tuple[Backend, dict[str, Any]]]:
        import importlib.util

        from twin.emulators.hil import start_emulators
        from twin.emulators.ur_controller import pick_loopback_host
        from twin.real.backend import HilRealBackend, RealBackend

        rtde = name == "hil" and importlib.util.find_spec("rtde_control") is not None
        em = start_emulators(
            "pick_cup", arm_wire="rtde" if rtde else "adapter", ur_host=pick_loopback_host() if rtde else None
        )
        try:
            if name == "hil":
                yield HilRealBackend(emulators=em), em.rig_config()
            else:
                yield RealBackend(arm_factory=em.arm_factory, confirm_motion=True), em.rig_config()
        finally:
            em.close()

    return case


CASES: dict[str, Case] = {"sim": _sim, "replay": _replay, "real": _emulated("real"), "hil": _emulated("hil")}


def test_every_registered_backend_has_a_conformance_case() -> None:
    assert set(registered_backends()) == set(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_backend_conforms(name: str, tmp_path: Path) -> None:
    for backend, config in CASES[name](tmp_path):
        assert backend.name == name
        check_backend(backend, config)
