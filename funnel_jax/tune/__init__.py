"""Gradient-based gain tuning through the closed-loop rollout, with optax: the spec, the loss, the loop.

``funnel-jax tune SPEC`` parses a tuning spec (:mod:`funnel_jax.tune.spec`: the parameters, their
bounds, the optimiser and the loss weights), differentiates the loss of the rollout over a robust
batch (:mod:`funnel_jax.tune.loss`) and steps the optimiser, saving its state after every step
(:mod:`funnel_jax.tune.loop`). Each module imports only those before it in that list.

May import the contract, ``model``, ``sim`` and ``sweep`` (a tuning spec's ``[base]`` and axes are a
sweep's); never ``analysis``, ``study``, ``bench`` or ``cli``; ``bench`` and ``cli`` import it. The
names below are the public names of the three modules, at the package's own path.
"""
from funnel_jax.tune.loop import (
    RUN_ALWAYS,
    RUN_IF_SET,
    STATE_FILE,
    TuneResult,
    best_toml,
    load_state,
    run_table,
    run_tune,
)
from funnel_jax.tune.loss import (
    FORWARD_MAX_PARAMS,
    HARDWARE_METRICS,
    auto_mode,
    loss_config,
    loss_terms,
    make_loss,
    robust_params,
    total,
    value_and_grad,
)
from funnel_jax.tune.spec import (
    DEFAULT_BOUNDS,
    GRADIENT_MODES,
    HARDWARE_TERMS,
    LOSS_KEYS,
    TOP_KEYS,
    TUNE_KEYS,
    UNSUPPORTED_OPTIMIZERS,
    LossWeights,
    TuneSpec,
    apply_values,
    block_steps_for,
    initial_u,
    parse_tune_spec,
    to_unconstrained,
    to_value,
    values,
)

__all__ = [
    "DEFAULT_BOUNDS", "FORWARD_MAX_PARAMS", "GRADIENT_MODES", "HARDWARE_METRICS", "HARDWARE_TERMS", "LOSS_KEYS",
    "RUN_ALWAYS", "RUN_IF_SET", "STATE_FILE", "TOP_KEYS", "TUNE_KEYS", "UNSUPPORTED_OPTIMIZERS", "LossWeights",
    "TuneResult", "TuneSpec", "apply_values", "auto_mode", "best_toml", "block_steps_for", "initial_u", "load_state",
    "loss_config", "loss_terms", "make_loss", "parse_tune_spec", "robust_params", "run_table", "run_tune",
    "to_unconstrained", "to_value", "total", "value_and_grad", "values",
]
