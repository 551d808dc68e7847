"""Named vehicle profiles: run settings and parameter overrides for a physically plausible vehicle.

A profile is applied first; the user's own settings (``--set``, ``[base.params]``, run options)
override it. ``funnel-jax simulate --profile asv-small``, ``[base] profile = "asv-small"`` in a
sweep or tune spec. The numbers and where they come from: docs/guide/real-boat.md, "A small ASV: the asv-small
profile".
"""
from __future__ import annotations

import difflib
from typing import Any, NamedTuple


class Profile(NamedTuple):
    description: str
    run: dict[str, Any]  # RunConfig fields
    params: dict[str, Any]  # parameter overrides (any --set name)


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
}


class ProfileError(ValueError):
    """An unknown profile name."""


def get(name: str) -> Profile:
    if name in PROFILES:
        return PROFILES[name]
    close = difflib.get_close_matches(name, list(PROFILES), n=1, cutoff=0.4)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ProfileError(f"unknown profile {name!r}{hint} (profiles: {', '.join(sorted(PROFILES))})")


def apply(name: str | None, run: dict[str, Any], overrides: dict[str, Any]) -> tuple[dict, dict]:
    """(run settings, overrides) with the profile ``name`` underneath the given ones (None: unchanged)."""
    if name is None:
        return run, overrides
    if not isinstance(name, str):
        raise ProfileError(f"profile: expected a name (str), got {name!r}")
    prof = get(name)
    return {**prof.run, **run}, {**prof.params, **overrides}
