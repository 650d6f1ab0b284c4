"""Robot dynamics with pinocchio: models from URDF, the momentum observer, friction models."""

from pipelines.dynamics.observer import DEFAULT_GAIN, MomentumObserver, momentum_observer, observer_gain
from pipelines.dynamics.robot import N_JOINTS, RobotModel, RobotModelError, Tool, load_robot, resolve_urdf

__all__ = [
    "DEFAULT_GAIN",
    "N_JOINTS",
    "MomentumObserver",
    "RobotModel",
    "RobotModelError",
    "Tool",
    "load_robot",
    "momentum_observer",
    "observer_gain",
    "resolve_urdf",
]
