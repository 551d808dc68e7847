"""The ``funnel-jax`` command line: one module per command, each a thin layer over the library; it may import every layer, and none imports it."""
