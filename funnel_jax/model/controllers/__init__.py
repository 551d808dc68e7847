"""Controllers: one module per law, each registering itself with :data:`funnel_jax.registry.controllers`.

``base`` defines what a controller is (:class:`Controller`, :class:`Measurement`,
:class:`Reference`, :class:`ControlOutput`); ``funnel`` is the paper's law and its variants.
"""
from funnel_jax.model.controllers.base import Controller, ControlOutput, Measurement, Reference

__all__ = ["ControlOutput", "Controller", "Measurement", "Reference"]
