"""The corpus r01..r22 (docs/facts.md, "The corpus"), bound to the component library.

Robot files live in ``components/robots/<id>.toml`` (package data). Every
function takes a corpus id (``r01``) or a path to any robot file.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from components import REGISTRY
from legbots_core.errors import LegbotsError
from legbots_core.robot import CompiledRobot, CompileFn, RobotSpec, compile_robot, load_robot
from legbots_core.robot.assembly import place, plain_compile
from legbots_core.solid import DEFAULT_SETTINGS, CompileSettings

ROBOTS_DIR = Path(__file__).parent / "robots"


class CorpusError(LegbotsError):
    """A name is neither a corpus id nor a robot file."""


def ids() -> list[str]:
    """The shipped corpus ids, sorted."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))


def robot_path(robot: str | Path) -> Path:
    """The file of corpus id ``robot``, or ``robot`` itself when it is a path.

    Raises:
        CorpusError: neither a corpus id nor an existing file.
    """
    s = str(robot)
    candidate = ROBOTS_DIR / f"{s}.toml"
    if "/" not in s and not s.endswith(".toml") and candidate.is_file():
        return candidate
    p = Path(s)
    if p.is_file():
        return p
    raise CorpusError(f"{s!r} is neither a corpus robot ({', '.join(ids()) or 'none'}) "
                      "nor a robot file")


def load(robot: str | Path) -> RobotSpec:
    """Read and validate a corpus robot or robot file against :data:`components.REGISTRY`.

    Raises:
        CorpusError: unknown name.
        RobotFileError: invalid file.
    """
    return load_robot(robot_path(robot), REGISTRY)


def compile(robot: str | Path | RobotSpec, values: Mapping[str, float] | None = None,
            settings: CompileSettings = DEFAULT_SETTINGS,
            compile_fn: CompileFn = plain_compile) -> CompiledRobot:
    """Compile a corpus robot (or a robot file, or a loaded spec) at ``values``.

    Raises:
        CorpusError: unknown name.
        RobotFileError: invalid file or parameter values.
    """
    spec = robot if isinstance(robot, RobotSpec) else load(robot)
    return compile_robot(spec, REGISTRY, values, settings, compile_fn)


def counts(spec: RobotSpec) -> tuple[int, int]:
    """(legs, motors) of ``spec`` without compiling: tips of the builds, and joints.

    Raises:
        RobotFileError: a component rejects the default parameter values.
    """
    pl = place(spec, REGISTRY, spec.resolve())
    return sum(len(b.tips()) for b in pl.builds.values()), len(spec.nodes) - 1
