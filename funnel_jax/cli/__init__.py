"""The ``funnel-jax`` command line: a thin layer over the library; it may import every layer, and none imports it."""
