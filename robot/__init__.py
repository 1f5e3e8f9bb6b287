"""robot/: what the robot is. Imports nothing else of the package."""

from .description import (
    DEFAULT_ROBOT,
    FLIPPER_NAMES,
    MIRRORED_FLIPPERS,
    TRACK_NAMES,
    BodySpec,
    FlipperSpec,
    RobotDescription,
    RobotDescriptionError,
    TrackSpec,
)

__all__ = [
    "DEFAULT_ROBOT",
    "FLIPPER_NAMES",
    "MIRRORED_FLIPPERS",
    "TRACK_NAMES",
    "BodySpec",
    "FlipperSpec",
    "RobotDescription",
    "RobotDescriptionError",
    "TrackSpec",
]
