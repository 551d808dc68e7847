"""funnel_jax: batched, differentiable simulation of the safe robust adaptive funnel
backstepping controller for an underactuated marine robot (eqs 1-26 of the paper).

Importing the package enables float64 in JAX (``jax_enable_x64``) so that faithful
float64 reproduction is available; each run still computes in ``RunConfig.dtype``.
"""
import jax as _jax

_jax.config.update("jax_enable_x64", True)

from funnel_jax import registry  # noqa: E402
from funnel_jax.sim.components import default_params  # noqa: E402
from funnel_jax.config import RunConfig  # noqa: E402
from funnel_jax.model.controllers.base import ControlOutput, Controller, Measurement, Reference  # noqa: E402
from funnel_jax.sim.integrators import Integrator  # noqa: E402
from funnel_jax.model.plants.base import Plant, PlantState  # noqa: E402
from funnel_jax.model.scenarios.base import Scenario  # noqa: E402
from funnel_jax.params import (  # noqa: E402
    ControllerParams,
    MetricParams,
    Params,
    ScenarioParams,
    VesselParams,
    batch_axes,
    batch_size,
    broadcast_batch,
)
from funnel_jax.model.actuators import ActuatorParams  # noqa: E402
from funnel_jax.model.sensors import SensorParams  # noqa: E402
from funnel_jax.sim.rollout import RolloutResult, rollout, rollout_batch, simulate, simulate_batch  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "ActuatorParams",
    "ControlOutput",
    "Controller",
    "ControllerParams",
    "Integrator",
    "Measurement",
    "Plant",
    "PlantState",
    "Reference",
    "Scenario",
    "default_params",
    "registry",
    "MetricParams",
    "Params",
    "RolloutResult",
    "RunConfig",
    "ScenarioParams",
    "SensorParams",
    "VesselParams",
    "batch_axes",
    "batch_size",
    "broadcast_batch",
    "rollout",
    "rollout_batch",
    "simulate",
    "simulate_batch",
]
