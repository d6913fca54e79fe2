"""legbots_core: the pure domain of legbots.

Geometry (CSG as data, meshes, voxel dynamics, collision shapes), components,
and later robots, controller, simulation, scores and the optimizer strategy.
Nothing here imports ray, zenoh, zarr or typer.
"""

__version__ = "0.1.0"
