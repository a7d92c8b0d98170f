"""Pure estimation and control for the gentle grasp: no simulator, no driver, no GUI.

Everything here takes plain arrays and dataclasses (Tac3D-shaped frames, gripper width) and
returns plain data, so the same code drives the real rig and the PyBullet twin. It imports
numpy (and filterpy's resamplers lazily, when asked for by name) and nothing from ``twin``.
"""

from __future__ import annotations

from controllers.contact import (
    DEFAULT_CONTACT_THRESHOLD_N,
    DEFAULT_POINT_THRESHOLD_N,
    ContactState,
    GraspContact,
    SensorContact,
    contact_coefficient,
    grasp_contact,
    sensor_contact,
    split_normal_tangential,
)
from controllers.errors import (
    ConfigError,
    ControllerError,
    InvalidFrameError,
    PhaseError,
    UnknownNameError,
)
from controllers.grasp import ControllerOutput, GraspConfig, GraspController, GripperCommand, Phase
from controllers.particle_filter import (
    OBSERVATION_MODELS,
    Estimate,
    FilterConfig,
    ObservationModel,
    PaperObservationModel,
    ParticleFilter,
    make_observation_model,
    register_observation_model,
    weighted_quantile,
)
from controllers.resampling import RESAMPLERS, get_resampler

__all__ = [
    "DEFAULT_CONTACT_THRESHOLD_N",
    "DEFAULT_POINT_THRESHOLD_N",
    "OBSERVATION_MODELS",
    "RESAMPLERS",
    "ConfigError",
    "ContactState",
    "ControllerError",
    "ControllerOutput",
    "Estimate",
    "FilterConfig",
    "GraspConfig",
    "GraspContact",
    "GraspController",
    "GripperCommand",
    "InvalidFrameError",
    "ObservationModel",
    "PaperObservationModel",
    "ParticleFilter",
    "Phase",
    "PhaseError",
    "SensorContact",
    "UnknownNameError",
    "contact_coefficient",
    "get_resampler",
    "grasp_contact",
    "make_observation_model",
    "register_observation_model",
    "sensor_contact",
    "split_normal_tangential",
    "weighted_quantile",
]
