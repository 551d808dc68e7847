"""Scenarios: the reference path, water current and disturbances a run is measured on."""
