"""The model: controllers (eqs 8-26), plants (eqs 1-2, the Otter), scenarios, sensors, actuators, profiles.

Pure functions of one run over NamedTuple pytrees, written so that trailing batch axes pass
through (:mod:`funnel_jax.model.layout`). May import only :mod:`funnel_jax.registry`,
:mod:`funnel_jax.domains` and its own modules; never ``params``, ``sim`` or anything above.
"""
