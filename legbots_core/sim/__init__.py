"""Simulation: the PyBullet world of a compiled robot, and the evaluation loop."""
