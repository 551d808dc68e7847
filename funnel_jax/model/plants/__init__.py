"""Plants: one module per hull, each registering itself with :data:`funnel_jax.registry.plants`."""
from funnel_jax.model.plants.base import Plant, PlantState

__all__ = ["Plant", "PlantState"]
