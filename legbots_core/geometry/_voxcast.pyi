"""The voxel ray caster in C (``_voxcast.c``); see :func:`legbots_core.geometry.voxel._cast`."""

def cast(tri: memoryview, shift0: float, shift1: float, pitch: float, nx: int,
         offsets: memoryview) -> bytearray: ...
