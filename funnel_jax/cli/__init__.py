"""The ``funnel-jax`` command line: one module per command, each a thin layer over the library.

May import every layer; none imports it.
"""
