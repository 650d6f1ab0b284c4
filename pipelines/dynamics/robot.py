"""Robot models from URDF with pinocchio: rotor inertia, a tool at the flange, nominal vs true.

A `RobotModel` is what both the twin's physics (with a unit's *true* parameters) and a controller's
momentum observer (with the *nominal* URDF plus the declared tool) compute dynamics with.
"""

from __future__ import annotations

import hashlib
import sysconfig
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

N_JOINTS = 6

#: Robot models known by name; any other value of `robot` is read as a URDF path.
BUILTIN_URDFS = {"ur5": "ur_description/urdf/ur5_robot.urdf"}

#: Reflected rotor inertia (J_m * G^2, kg m^2) a real gear-motor adds per joint, by robot model.
DEFAULT_ROTOR_INERTIA = {
    "ur5": (2.0, 2.0, 1.0, 0.4, 0.4, 0.4),
    "m0609": (2.648, 2.648, 1.370, 0.634, 0.634, 0.633),
}


class RobotModelError(ValueError):
    """A URDF that cannot be loaded or does not describe a 6-joint serial arm."""


@dataclass(frozen=True)
class Tool:
    """A tool rigidly attached to the flange: mass in kg, centre of mass in the flange frame in m."""

    mass_kg: float = 0.0
    com_m: tuple[float, float, float] = (0.0, 0.0, 0.05)

    def inertia(self) -> pin.Inertia:
        """Return the tool's spatial inertia about the flange (a point mass plus a small solid sphere)."""
        radius = 0.04
        rot = np.eye(3) * (0.4 * self.mass_kg * radius**2)
        return pin.Inertia(self.mass_kg, np.asarray(self.com_m, dtype=float), rot)


def example_robot_data_dir() -> Path:
    """Return the folder holding example-robot-data's robot descriptions (installed as a cmeel wheel)."""
    for key in ("purelib", "platlib"):
        path = Path(sysconfig.get_paths()[key]) / "cmeel.prefix/share/example-robot-data/robots"
        if path.is_dir():
            return path
    raise RobotModelError("example-robot-data is not installed: `pip install example-robot-data`")


def resolve_urdf(robot: str | Path) -> Path:
    """Return the URDF path for a built-in robot name (e.g. 'ur5') or an explicit URDF path."""
    if str(robot).lower() in BUILTIN_URDFS:
        return example_robot_data_dir() / BUILTIN_URDFS[str(robot).lower()]
    path = Path(robot)
    if path.is_file():
        return path
    builtin = ", ".join(BUILTIN_URDFS)
    if isinstance(robot, Path) or path.suffix or len(path.parts) > 1:
        raise RobotModelError(f"no URDF file at {path} (give an existing .urdf file or a built-in robot "
                              f"name: {builtin})")
    raise RobotModelError(f"no built-in robot named {robot!r} and no URDF file of that name (built-in: {builtin})")


def file_sha256(path: Path) -> str:
    """Return the hex sha256 of a file's bytes (read in blocks, never the whole file at once)."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


@dataclass
class RobotModel:
    """A pinocchio model of a 6-joint arm with its data buffers and where it came from."""

    model: pin.Model
    urdf_path: Path
    urdf_sha256: str
    tool: Tool = field(default_factory=Tool)
    data: pin.Data = field(init=False)

    def __post_init__(self) -> None:
        self.data = self.model.createData()

    @property
    def torque_limits(self) -> np.ndarray:
        """Per-joint torque limits from the URDF in Nm."""
        return np.asarray(self.model.effortLimit, dtype=float).copy()

    @property
    def velocity_limits(self) -> np.ndarray:
        """Per-joint speed limits from the URDF in rad/s."""
        return np.asarray(self.model.velocityLimit, dtype=float).copy()

    @property
    def rotor_inertia(self) -> np.ndarray:
        """Reflected rotor inertia added to the diagonal of M(q), kg m^2."""
        return np.asarray(self.model.armature, dtype=float).copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Return the full symmetric joint-space inertia matrix M(q) incl. rotor inertia (crba fills one triangle)."""
        upper = pin.crba(self.model, self.data, q)
        return np.triu(upper) + np.triu(upper, 1).T

    def copy(self) -> RobotModel:
        """Return an independent copy (its own pinocchio model and data)."""
        return RobotModel(self.model.copy(), self.urdf_path, self.urdf_sha256, self.tool)


def load_robot(robot: str | Path = "ur5", rotor_inertia: np.ndarray | tuple[float, ...] | None = None,
               tool: Tool | None = None) -> RobotModel:
    """Load a 6-joint arm from a built-in name or URDF path, add rotor inertia and attach a tool.

    `rotor_inertia=None` uses the known value for a built-in model or for a URDF whose file stem
    matches one (e.g. m0609.urdf), zero otherwise. Geometry (meshes) is never loaded.
    """
    path = resolve_urdf(robot)
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise RobotModelError(f"cannot load URDF {path}: {exc}") from exc
    if model.nv != N_JOINTS or model.nq != N_JOINTS:
        raise RobotModelError(f"{path} has nq={model.nq}, nv={model.nv}; Cobot Fleet needs a 6-joint serial arm")
    model.armature = _rotor_inertia_for(path, rotor_inertia)
    tool = tool or Tool()
    if tool.mass_kg > 0:
        last = model.njoints - 1
        model.inertias[last] = model.inertias[last] + flange_placement(model).act(tool.inertia())
    return RobotModel(model, path, file_sha256(path), tool)


def flange_placement(model: pin.Model) -> pin.SE3:
    """Return the flange frame's placement in the last joint's frame (tool0 if present, else identity)."""
    last = model.njoints - 1
    for name in ("tool0", "flange", "link6", "ee_link"):
        if model.existFrame(name) and model.frames[model.getFrameId(name)].parentJoint == last:
            return model.frames[model.getFrameId(name)].placement
    return pin.SE3.Identity()


def _rotor_inertia_for(path: Path, rotor_inertia: np.ndarray | tuple[float, ...] | None) -> np.ndarray:
    if rotor_inertia is not None:
        values = np.asarray(rotor_inertia, dtype=float)
    else:
        key = next((k for k in DEFAULT_ROTOR_INERTIA if k in path.stem.lower()), None)
        values = np.asarray(DEFAULT_ROTOR_INERTIA[key] if key else np.zeros(N_JOINTS), dtype=float)
    if values.shape != (N_JOINTS,) or np.any(values < 0):
        raise RobotModelError(f"rotor inertia must be 6 non-negative values, got {values.tolist()}")
    return values
