"""Processes and wiring: the CLI, and later the coordinator, Ray actors, zenoh streaming, viewer."""
