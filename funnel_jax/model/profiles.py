"""Named profiles: run settings and parameter overrides that describe a vehicle or a way of running a law.

A profile is applied first; the user's own settings (``--set``, ``[base.params]``, run options)
override it, except its ``fixed`` run settings, which define it (funnel_jax.sim.inputs.build_run).
``funnel-jax simulate --profile asv-small``, ``[base] profile = "digital"`` in a sweep or tune spec.

- ``asv-small``: a small surface vessel's sensors and thrusters; the numbers and where they come from:
  docs/guide/real-boat.md, "A small ASV: the asv-small profile".
- ``digital``: any law as a digital controller at T_c (docs/guide/verification.md, "The digital law").
"""
from __future__ import annotations

import difflib
from typing import Any, NamedTuple


class Profile(NamedTuple):
    description: str
    run: dict[str, Any]  # RunConfig fields
    params: dict[str, Any]  # parameter overrides (any --set name)
    fixed: frozenset[str] = frozenset()  # run settings of ``run`` that define the profile: no other value allowed


PROFILES: dict[str, Profile] = {
    "asv-small": Profile(
        "a ≈ 50 kg surface vessel (the paper's hull, Table 1) with an RTK GNSS, a MEMS AHRS and gyro, a speed "
        "log, sampled at 50 Hz, and a pair of small thrusters (saturation, rate limit, lag)",
        {"control": "sampled", "sensor": "noisy", "actuator": "lag"},
        {
            "sensor.control_period": 0.02,     # 50 Hz control loop
            "sensor.gnss_period": 0.1,         # 10 Hz RTK fixes, held in between
            "sensor.sigma_p": 0.02,            # m, RTK (≈ 1 cm + 1 ppm CEP, doubled for water)
            "sensor.sigma_v": 0.05,            # m/s, GNSS velocity
            "sensor.sigma_psi": 0.0175,        # rad, 1° heading (MEMS AHRS)
            "sensor.sigma_yaw_rate": 0.001,           # rad/s, MEMS gyro (0.007 °/s/√Hz over 25 Hz, rounded up)
            "sensor.sigma_u": 0.05,            # m/s, surge speed (speed log / GNSS-derived)
            "actuator.tau_sat": [80.0, 24.0],  # N, N m: 2 thrusters × 40 N (reverse-limited), lever ±0.3 m
            "actuator.rate_max": [400.0, 120.0],  # N/s, N m/s: 0 → full in 0.2 s
            "actuator.t_a": [0.1, 0.1],        # s, propeller-speed time constant
        },
    ),
    # The paper's law as a computer runs it: sampled every T_c, the controller's states integrated at T_c
    # (eqs 11, 20, 21 by forward Euler), τ held in between. Exact sensors and an ideal actuator, so that
    # only the sampling differs from the continuous loop; stagewise output, so that the plant's
    # integrator keeps its order between samples. The loop's right-hand side is continuous between
    # samples: its event times converge as the plant's step shrinks at a fixed T_c (the continuous
    # loop's do not: ρ̂ sign(z) of eq (19) is discontinuous). With T_c = dt and Euler it is the
    # continuous loop bit for bit.
    "digital": Profile(
        "any law as a digital controller at T_c = sensor.control_period (1 ms, the paper's MATLAB step, unless "
        "set), with exact sensors and an ideal actuator",
        {"control": "sampled", "sensor": "exact", "actuator": "ideal", "actuator_output": "stagewise"},
        {"sensor.control_period": 0.001},
        frozenset({"control", "sensor", "actuator", "actuator_output"}),
    ),
}


class ProfileError(ValueError):
    """An unknown profile name."""


def get(name: str) -> Profile:
    """The profile ``name``; ProfileError naming the closest one if there is none."""
    if name in PROFILES:
        return PROFILES[name]
    close = difflib.get_close_matches(name, list(PROFILES), n=1, cutoff=0.4)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ProfileError(f"unknown profile {name!r}{hint} (profiles: {', '.join(sorted(PROFILES))})")
