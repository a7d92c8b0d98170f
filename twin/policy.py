"""Policies as controllers by name: ``policy:MODULE:NAME`` is :class:`controllers.policy.PolicyController`
running the callable ``NAME`` of the importable module ``MODULE`` (observation vector -> closing travel in
mm), on any backend the controllers run on, the rig included, with the controller's safety limits. The
module is imported when the name is first resolved (the command line checks it when it is parsed)."""

from __future__ import annotations

import importlib
import re
from typing import Any

from twin.errors import TwinConfigError, brief

__all__ = ["POLICY_PREFIX", "is_policy_name", "load_policy", "policy_factory"]

POLICY_PREFIX = "policy:"
_SPEC = re.compile(r"^policy:([A-Za-z_][\w.]{0,200}):([A-Za-z_]\w{0,100})$")


def is_policy_name(name: str) -> bool:
    return isinstance(name, str) and name.startswith(POLICY_PREFIX)


def load_policy(name: str) -> Any:
    """The callable of ``policy:MODULE:NAME`` (a one-line :class:`TwinConfigError` if it is not one)."""
    m = _SPEC.match(name)
    if m is None:
        raise TwinConfigError(f"controller {brief(name)}: a policy is named policy:MODULE:NAME")
    module, attr = m.groups()
    try:
        mod = importlib.import_module(module)
    except Exception as e:  # not found, or it raised on import
        raise TwinConfigError(f"controller {brief(name)}: cannot import {module}: {type(e).__name__}: "
                              f"{brief(str(e), limit=200, quote=False)}") from None  # fmt: skip
    fn = getattr(mod, attr, None)
    if not callable(fn):
        raise TwinConfigError(f"controller {brief(name)}: {module} has no callable {attr}")
    return fn


def policy_factory(name: str) -> Any:
    """A controller factory (``factory(scenario, grasp_config)``) for the policy ``name``."""
    from controllers.policy import PolicyController

    policy = load_policy(name)
    return lambda scenario, cfg: PolicyController(cfg, policy)
