"""Build of the compiled kernels (everything else is in pyproject.toml).

The simulation's hot loops are C extensions (docs/sim-speed.md); setuptools builds
them when the package is installed, so the quick start's ``make`` needs a C compiler
and the Python headers. Floating point is kept strict: no fused multiply-add
contraction and no fast-math, so the kernels compute the same numbers as their
Python references.
"""

from setuptools import Extension, setup  # type: ignore[import-untyped]

STRICT_FP = ["-O2", "-std=c11", "-ffp-contract=off", "-fno-fast-math", "-Wall", "-Wextra"]

KERNELS: list[Extension] = [
    # The 1 ms step loop through Bullet's C client API, found at run time in pybullet's
    # own extension (dlopen/dlsym: no link against pybullet).
    Extension("legbots_core.sim._steploop", ["legbots_core/sim/_steploop.c"],
              extra_compile_args=STRICT_FP, libraries=["dl"]),
    Extension("legbots_core.sim._ikkernel", ["legbots_core/sim/_ikkernel.c"],
              extra_compile_args=STRICT_FP),
    # The voxel ray caster (legbots_core/geometry/voxel.py, whose numpy caster is its oracle).
    Extension("legbots_core.geometry._voxcast", ["legbots_core/geometry/_voxcast.c"],
              extra_compile_args=STRICT_FP),
    # The geometry's small matrix products (legbots_core/geometry/transforms.mul, whose
    # numpy product is its oracle).
    Extension("legbots_core.geometry._products", ["legbots_core/geometry/_products.c"],
              extra_compile_args=STRICT_FP),
]

setup(ext_modules=KERNELS)
