"""The one description of a TRADR / Absolem-class tracked robot.

Every number about the robot lives here and nowhere else; the simulator, the
policies and the hardware layer read joint names, order, limits and units from
this module.

Source of the default numbers: the public TRADR / NIFTi robot description
(BlueBotics Absolem platform as used in the EU TRADR project): body collision box about
0.50 x 0.24 x 0.14 m, track centres at y = +-0.1985 m, tracks about 0.68 m long
with end wheels of radius 0.09 m at x = +-0.25 m, flippers of 0.35 m pivoting on
those wheel axes with a 0.03 m tip wheel, 0.05 m wide and 0.75 kg each, total
mass 30-38 kg, track speed up to 0.4 m/s, turning 0.5 rad/s, flipper speed
about 0.8 rad/s.  Values marked "assumed" below are not in that description; they are
physically plausible for a robot of this class.

Units: SI throughout (m, kg, s, rad, N m).  Frames: the base frame has its
origin midway between the four wheel axes, at axle height; +x forward, +y left,
+z up.  A flipper angle of 0 points the flipper straight out along the track
(front flippers forward, rear flippers backward); positive angles lift the tip
for all four flippers.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, fields


class RobotDescriptionError(ValueError):
    """A robot description value is invalid; the message names the field."""


def _require_positive(owner: str, obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise RobotDescriptionError(f"{owner}.{f.name} must be finite, got {value!r}")
            if f.metadata.get("positive", False) and value <= 0:
                raise RobotDescriptionError(f"{owner}.{f.name} must be > 0, got {value!r}")


def _pos(default: float) -> float:
    return field(default=default, metadata={"positive": True})


@dataclass(frozen=True)
class BodySpec:
    """The central body box (electronics, batteries)."""

    length: float = _pos(0.50)
    width: float = _pos(0.24)
    height: float = _pos(0.14)
    mass: float = _pos(22.0)  # assumed: leaves 32 kg total with tracks and flippers
    # Box centre above the wheel axes: leaves 0.04 m of belly clearance on flat ground.
    z_offset: float = 0.02

    def __post_init__(self) -> None:
        _require_positive("body", self)


@dataclass(frozen=True)
class TrackSpec:
    """One main track (left and right are mirror images)."""

    y_offset: float = _pos(0.1985)  # track centre plane, +-y
    wheel_x: float = _pos(0.25)  # end wheel axes at x = +-wheel_x
    wheel_radius: float = _pos(0.09)
    width: float = _pos(0.097)  # assumed: fills the space between body and flipper
    mass: float = _pos(3.5)  # assumed, per track (belt, wheels, gearbox)
    # Road wheels between the end wheels carry the belt's bottom run: they spread the
    # load along the track, which is what makes skid-steer turning resistance realistic.
    road_wheels: int = 3  # assumed
    max_speed: float = _pos(0.4)  # m/s belt speed
    max_acceleration: float = _pos(1.0)  # assumed, m/s^2
    max_yaw_rate: float = _pos(0.5)  # rad/s, turning on the spot
    encoder_counts_per_m: float = _pos(20000.0)  # assumed: belt travel per motor encoder count
    rated_torque: float = _pos(40.0)  # assumed, N m: the drive's torque unit (0x6076) for the belt motors

    def __post_init__(self) -> None:
        _require_positive("track", self)

    @property
    def length(self) -> float:
        """Overall track length, wheel to wheel including the wheels."""
        return 2.0 * (self.wheel_x + self.wheel_radius)


@dataclass(frozen=True)
class FlipperSpec:
    """One flipper (all four share the geometry)."""

    length: float = _pos(0.35)  # pivot axis to tip-wheel axis
    pivot_radius: float = _pos(0.09)  # assumed: just inside the track wheel, so flat flippers do not load the floor
    tip_radius: float = _pos(0.03)
    width: float = _pos(0.05)
    mass: float = _pos(0.75)
    gap: float = 0.005  # assumed: lateral clearance between main track and flipper
    # Hard joint limits (mechanical end stops) and the soft limits the safety
    # supervisor enforces before anything is sent to a drive.
    lower_limit: float = math.radians(-120.0)
    upper_limit: float = math.radians(175.0)
    soft_lower_limit: float = math.radians(-110.0)
    soft_upper_limit: float = math.radians(165.0)
    max_velocity: float = _pos(0.8)  # rad/s
    max_acceleration: float = _pos(4.0)  # assumed, rad/s^2
    max_jerk: float = _pos(40.0)  # assumed, rad/s^3
    # Compliance on the real robot is a flipper torque limit; the policy chooses it
    # between min_torque (soft) and max_torque (stiff).
    max_torque: float = _pos(80.0)  # assumed, N m, gearbox rating
    min_torque: float = _pos(15.0)  # assumed, N m, softest compliance setting
    encoder_counts_per_rev: int = 65536  # assumed: absolute encoder on the flipper axis

    def __post_init__(self) -> None:
        _require_positive("flipper", self)
        if not self.lower_limit < self.soft_lower_limit < self.soft_upper_limit < self.upper_limit:
            raise RobotDescriptionError(
                "flipper limits must satisfy lower_limit < soft_lower_limit < "
                f"soft_upper_limit < upper_limit, got {self.lower_limit}, {self.soft_lower_limit}, "
                f"{self.soft_upper_limit}, {self.upper_limit}"
            )
        if self.min_torque > self.max_torque:
            raise RobotDescriptionError(
                f"flipper.min_torque ({self.min_torque}) must not exceed flipper.max_torque ({self.max_torque})"
            )


# Joint order used everywhere: actions, observations, CAN node tables, logs.
FLIPPER_NAMES: tuple[str, ...] = ("front_left", "front_right", "rear_left", "rear_right")
TRACK_NAMES: tuple[str, ...] = ("left", "right")
# Index in FLIPPER_NAMES of each flipper's left-right mirror image (front_left <-> front_right, ...).
MIRRORED_FLIPPERS: tuple[int, ...] = tuple(
    FLIPPER_NAMES.index(n.replace("left", "@").replace("right", "left").replace("@", "right")) for n in FLIPPER_NAMES
)


@dataclass(frozen=True)
class RobotDescription:
    """A TRADR/Absolem-class robot: body, two main tracks, four flippers."""

    name: str = "tradr_absolem"
    body: BodySpec = field(default_factory=BodySpec)
    track: TrackSpec = field(default_factory=TrackSpec)
    flipper: FlipperSpec = field(default_factory=FlipperSpec)
    source: str = "TRADR/NIFTi public robot description (BlueBotics Absolem), see robot/description.py"

    # -- names and order ----------------------------------------------------
    @property
    def flipper_names(self) -> tuple[str, ...]:
        return FLIPPER_NAMES

    @property
    def track_names(self) -> tuple[str, ...]:
        return TRACK_NAMES

    def flipper_joint_name(self, flipper: str) -> str:
        return f"{flipper}_flipper_joint"

    @property
    def flipper_joint_names(self) -> tuple[str, ...]:
        return tuple(self.flipper_joint_name(n) for n in FLIPPER_NAMES)

    # -- geometry -----------------------------------------------------------
    @property
    def total_mass(self) -> float:
        return self.body.mass + 2 * self.track.mass + 4 * self.flipper.mass

    @property
    def track_separation(self) -> float:
        """Distance between the track centre planes (the B of the skid-steer model)."""
        return 2.0 * self.track.y_offset

    @property
    def flipper_y_offset(self) -> float:
        """Centre plane of the flippers, outside the main tracks."""
        return self.track.y_offset + 0.5 * self.track.width + self.flipper.gap + 0.5 * self.flipper.width

    def flipper_pivot(self, flipper: str) -> tuple[float, float, float]:
        """Pivot point of a flipper in the base frame."""
        if flipper not in FLIPPER_NAMES:
            raise RobotDescriptionError(f"unknown flipper {flipper!r}; allowed: {', '.join(FLIPPER_NAMES)}")
        x = self.track.wheel_x if flipper.startswith("front") else -self.track.wheel_x
        y = self.flipper_y_offset if flipper.endswith("left") else -self.flipper_y_offset
        return (x, y, 0.0)

    def flipper_points_forward(self, flipper: str) -> bool:
        return flipper.startswith("front")

    # -- identity -----------------------------------------------------------
    def to_dict(self) -> dict:
        return asdict(self)

    def description_hash(self) -> str:
        """A stable hash of every number in the description.

        Exported policies carry it; the loader refuses a policy trained for a
        different robot.
        """
        canonical = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()[:16]


DEFAULT_ROBOT = RobotDescription()
