"""The components a :class:`~funnel_jax.config.RunConfig` selects, resolved once, and their default parameters.

:func:`components` turns the names of a RunConfig into one :class:`Components` value; the rollout
resolves it once per trace and passes it down to every stage, so nothing below looks a name up
again and no module keeps dispatch state. The integrator is resolved to its solver value
(funnel_jax.sim.solvers.base.Solver): its order, error order, stages, whether a batch may be split over
the devices and whether its increment takes ``keep`` are attributes of that value, read where needed.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

from funnel_jax import registry
from funnel_jax.config import RunConfig, integrator_of
from funnel_jax.params import MetricParams, Params


class Components(NamedTuple):
    plant: object  # funnel_jax.model.plants.base.Plant
    controller: object  # funnel_jax.model.controllers.base.Controller
    scenario: object  # funnel_jax.model.scenarios.base.Scenario
    integrator: object  # funnel_jax.sim.solvers.base.Solver
    sensor: object  # funnel_jax.model.sensors.Sensor
    actuator: object  # funnel_jax.model.actuators.Actuator


# Static promises of RunConfig a controller factory may take as keyword options.
_PROMISES = ("l_is_one",)


def controller_of(cfg: RunConfig):
    """The controller ``cfg.controller`` made with the static promises of cfg it accepts (l_is_one)."""
    name = cfg.controller
    opts = {k: getattr(cfg, k) for k in _PROMISES if registry.controllers.accepts(name, k)}
    return registry.controllers.get(name, **opts)


@functools.lru_cache(maxsize=None)
def components(cfg: RunConfig) -> Components:
    """The plant, controller, scenario, integrator, sensor and actuator named by ``cfg`` (registry lookups, cached).

    Raises:
      ValueError: ``current_switch="located"`` with a scenario whose current does not depend on the position
        only through its zone (``Scenario.current_by_zone``; funnel_jax.sim.zones holds the zone over a step).
    """
    scenario = registry.scenarios.get(cfg.scenario)
    if cfg.current_switch == "located" and not scenario.current_by_zone:
        raise ValueError(f"current_switch='located' needs a scenario whose current depends on the position only "
                         f"through its zone (Scenario.current_by_zone); {cfg.scenario!r} does not declare it")
    return Components(registry.plants.get(cfg.plant), controller_of(cfg), scenario,
                      integrator_of(cfg.integrator), registry.sensors.get(cfg.sensor),
                      registry.actuators.get(cfg.actuator))


def default_params(cfg: RunConfig | None = None) -> Params:
    """Params with each group the default of the selected component (the task's MetricParams for metrics)."""
    cfg = cfg or RunConfig()
    c = components(cfg)
    return Params(c.plant.params, c.controller.params, c.scenario.params, MetricParams(), c.sensor.params,
                  c.actuator.params)
