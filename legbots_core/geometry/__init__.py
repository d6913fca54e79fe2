"""Geometry: CSG as data, meshes (manifold3d), voxels, mass properties, collision shapes."""
