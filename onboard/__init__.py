"""onboard/: what runs on the robot's computer, identically in the simulator.

State estimators, the observation builder, the action mapping and the flipper
trajectory generator.  Imports robot/ only (plus numpy, OpenCV, filterpy,
ruckig): the simulator and the hardware layer both use these pieces, so a
policy sees the same inputs in training and on the robot.
"""

from .action import ActionMapping, FlipperCommand
from .config import CONTROL_HZ, CYCLE_HZ, ActionSpec
from .estimation import EstimatorConfig, StateEstimator
from .observation import HeightmapSpec, ObservationBuilder, fill_missing
from .state import EstimatedState, SensorReading
from .trajectory import FlipperTrajectory

__all__ = [
    "CONTROL_HZ",
    "CYCLE_HZ",
    "ActionMapping",
    "ActionSpec",
    "EstimatedState",
    "EstimatorConfig",
    "FlipperCommand",
    "FlipperTrajectory",
    "HeightmapSpec",
    "ObservationBuilder",
    "SensorReading",
    "StateEstimator",
    "fill_missing",
]
