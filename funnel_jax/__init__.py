"""funnel_jax: batched, differentiable simulation of the safe robust adaptive funnel
backstepping controller for an underactuated marine robot (eqs 1-26 of the paper).

Importing the package enables float64 in JAX (``jax_enable_x64``) so that faithful
float64 reproduction is available; each run still computes in ``RunConfig.dtype``.

The names below are loaded on first use, so that ``import funnel_jax`` (and the command
line's ``--help``) does not import JAX, pandas or matplotlib until something needs them.
"""
import importlib as _importlib
import os as _os
import sys as _sys

if "jax" in _sys.modules and hasattr(_sys.modules["jax"], "config"):
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:  # read by JAX when it is imported
    _os.environ["JAX_ENABLE_X64"] = "1"

__version__ = "0.1.0"

# public name -> the module that defines it
_LAZY = {
    "registry": "funnel_jax.registry",
    "default_params": "funnel_jax.sim.components",
    "RunConfig": "funnel_jax.config",
    **{n: "funnel_jax.model.controllers.base" for n in ("ControlOutput", "Controller", "Measurement", "Reference")},
    **{n: "funnel_jax.sim.solvers.base" for n in ("Integrator", "Solver", "fixed_step")},
    "Plant": "funnel_jax.model.plants.base",
    "PlantState": "funnel_jax.model.plants.base",
    "Scenario": "funnel_jax.model.scenarios.base",
    **{n: "funnel_jax.params" for n in ("ControllerParams", "MetricParams", "Params", "ScenarioParams", "VesselParams",
                                        "batch_axes", "batch_size", "broadcast_batch")},
    "ActuatorParams": "funnel_jax.model.actuators",
    "SensorParams": "funnel_jax.model.sensors",
    **{n: "funnel_jax.sim.rollout"
       for n in ("RolloutResult", "rollout", "rollout_batch", "simulate", "simulate_batch")},
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        mod = _importlib.import_module(_LAZY[name])
        value = mod if name == "registry" else getattr(mod, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'funnel_jax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
