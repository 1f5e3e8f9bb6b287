"""Named sub-terrain generators and courses built from them.

Each generator is a function of a difficulty in [0, 1] and an RNG (Isaac Lab's
TerrainGeneratorCfg habit): it appends boxes to a course starting at the
current end of the course and returns the new end.  All geometry is boxes,
built into one static pybullet body with a compound collision shape, so the
broadphase sees a single object however many boxes a course has.

The robot drives along +x; the course is ``width`` wide, centred on y = 0.
Difficulty maps to the main dimension of each obstacle:

========== ================================================ =========
family     main dimension at difficulty 0 -> 1              extra
========== ================================================ =========
step_up    step height 0.05 -> 0.40 m                       (STEP_UP_MAX)
step_down  drop height 0.05 -> 0.50 m
stairs_up  slope 20 -> 40 deg, rise 0.10 -> 0.18 m           6 steps
stairs_down slope 20 -> 40 deg, rise 0.10 -> 0.18 m          6 steps
pallet     block height 0.08 -> 0.30 m, 0.8-1.2 m long       up and down
ramp       slope 5 -> 35 deg, 1.5 m long                     plateau
trench     gap 0.10 -> 0.50 m wide, 0.5 m deep
rough      block heights up to 0.03 -> 0.15 m, 0.2 m cells  2.5 m long
flat       (difficulty ignored)
========== ================================================ =========

``scale`` (the "terrain" randomisation term) multiplies the main dimension.

The highest step up times the largest terrain scale (0.40 m x 1.1 = 0.44 m) stays
below the highest step edge the raised front flippers can put a lifting contact on
(0.45 m at 75 deg, level base: sim/validation.step_reach_bound): above it, no flipper
controller crosses a step but by luck.  A drop has no such bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .config import TERRAIN_FAMILIES, ConfigError, TerrainConfig

FLOOR_BOTTOM = -3.0  # every floor box reaches down to here, so the ground is solid
APPROACH = 0.8  # m of flat ground before each obstacle
STEP_UP_MAX = 0.40  # m, step up at difficulty 1 (the module docstring says why not higher)
START_PAD = 1.0  # m of flat ground ahead of the robot's start position (x = 0)
EXIT = 1.2  # m of flat ground after each obstacle
END_PAD = 2.0  # m of flat ground after the last segment's exit
GOAL_MARGIN = 0.8  # the goal is this far past the last obstacle


@dataclass
class Box:
    centre: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    pitch: float = 0.0  # rotation about y (ramps)


@dataclass
class Segment:
    family: str
    difficulty: float
    x_start: float
    x_end: float
    params: dict = field(default_factory=dict)


@dataclass
class Course:
    boxes: list[Box] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)
    start_z: float = 0.0  # ground height under the robot at x = 0
    goal_x: float = 0.0
    width: float = 3.0

    @property
    def name(self) -> str:
        return "+".join(s.family for s in self.segments)

    def segment_at(self, x: float) -> Segment | None:
        """The segment whose stretch of course holds ``x``: from the start of its approach to the
        start of the next segment's (its exit floor included); None before the first one."""
        found = None
        for seg in self.segments:
            if seg.x_start <= x:
                found = seg
        return found


class CourseBuilder:
    """Appends floor and obstacles along x, tracking the current end and height.

    A generator leaves ``x`` at the end of its obstacle and ``z`` at the height
    of the ground that follows; the builder lays that exit floor.
    """

    def __init__(self, width: float, start_z: float = 0.0) -> None:
        self.course = Course(width=width, start_z=start_z)
        self.x = -1.5  # the pad behind the robot
        self.z = start_z
        self.floor(START_PAD + 1.5)

    def block(self, x0: float, x1: float, z_top: float, z_bottom: float = FLOOR_BOTTOM, y0: float | None = None, y1: float | None = None) -> None:
        w = self.course.width
        y0 = -0.5 * w if y0 is None else y0
        y1 = 0.5 * w if y1 is None else y1
        self.course.boxes.append(
            Box(
                centre=(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z_top + z_bottom)),
                half_extents=(0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.5 * (z_top - z_bottom)),
            )
        )

    def floor(self, length: float, z: float | None = None) -> None:
        if z is not None:
            self.z = z
        self.block(self.x, self.x + length, self.z)
        self.x += length


Generator = Callable[[CourseBuilder, float, np.random.Generator, float], dict]


def _lerp(a: float, b: float, d: float) -> float:
    return a + (b - a) * d


def flat(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    b.floor(2.0)
    return {}


def step_up(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    h = _lerp(0.05, STEP_UP_MAX, d) * scale
    b.floor(APPROACH)
    b.z += h
    return {"height": h}


def step_down(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    h = _lerp(0.05, 0.50, d) * scale
    b.floor(APPROACH)
    b.z -= h
    return {"height": h}


def _stairs(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float, up: bool) -> dict:
    angle = min(math.radians(_lerp(20.0, 40.0, d) * scale), math.radians(45.0))
    rise = _lerp(0.10, 0.18, d) * min(scale, 1.0 / 0.9)
    run = rise / math.tan(angle)
    steps = 6
    b.floor(APPROACH)
    for _ in range(steps):
        b.floor(run, b.z + (rise if up else -rise))
    return {"angle_deg": math.degrees(angle), "rise": rise, "run": run, "steps": steps}


def stairs_up(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    return _stairs(b, d, rng, scale, True)


def stairs_down(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    return _stairs(b, d, rng, scale, False)


def pallet(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    h = _lerp(0.08, 0.30, d) * scale
    length = float(rng.uniform(0.8, 1.2))
    base = b.z
    b.floor(APPROACH)
    b.floor(length, base + h)
    b.z = base
    return {"height": h, "length": length}


def ramp(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    angle = math.radians(min(_lerp(5.0, 35.0, d) * scale, 45.0))
    length = 1.5  # along the slope
    b.floor(APPROACH)
    dx, dz = length * math.cos(angle), length * math.sin(angle)
    thick = 0.2
    # A slab rotated about y, its top surface from (x, z) to (x + dx, z + dz),
    # plus a wedge of floor under it so nothing can fall through.
    cx = b.x + 0.5 * dx + 0.5 * thick * math.sin(angle)
    cz = b.z + 0.5 * dz - 0.5 * thick * math.cos(angle)
    b.course.boxes.append(Box((cx, 0.0, cz), (0.5 * length, 0.5 * b.course.width, 0.5 * thick), pitch=-angle))
    b.block(b.x, b.x + dx, b.z)
    b.x += dx
    b.z += dz
    return {"angle_deg": math.degrees(angle), "height": dz}


def trench(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    gap = _lerp(0.10, 0.50, d) * scale
    depth = 0.5
    b.floor(APPROACH)
    b.block(b.x, b.x + gap, b.z - depth)
    b.x += gap
    return {"gap": gap, "depth": depth}


def rough(b: CourseBuilder, d: float, rng: np.random.Generator, scale: float) -> dict:
    amp = _lerp(0.03, 0.15, d) * scale
    cell = 0.2
    length = 2.4
    b.floor(APPROACH)
    x0 = b.x
    b.floor(length)
    w = b.course.width
    nx, ny = int(round(length / cell)), int(round(w / cell))
    heights = rng.uniform(0.0, amp, size=(nx, ny)) * (rng.random((nx, ny)) < 0.7)
    for i in range(nx):
        for j in range(ny):
            if heights[i, j] > 0.005:
                y0 = -0.5 * w + j * cell
                b.block(x0 + i * cell, x0 + (i + 1) * cell, b.z + heights[i, j], b.z, y0, y0 + cell)
    return {"amplitude": amp}


GENERATORS: dict[str, Generator] = {
    "flat": flat,
    "step_up": step_up,
    "step_down": step_down,
    "stairs_up": stairs_up,
    "stairs_down": stairs_down,
    "pallet": pallet,
    "ramp": ramp,
    "trench": trench,
    "rough": rough,
}
assert set(GENERATORS) | {"mixed"} == set(TERRAIN_FAMILIES)


def build_course(
    family: str,
    difficulty: float,
    rng: np.random.Generator,
    config: TerrainConfig | None = None,
    scale: float = 1.0,
) -> Course:
    """A course of one family (or a mixed sequence) at the given difficulty."""
    config = config or TerrainConfig()
    if not 0.0 <= difficulty <= 1.0:
        raise ConfigError(f"terrain difficulty must be in [0, 1], got {difficulty!r}")
    if family == "mixed":
        picks = rng.choice(len(config.mixed_families), size=config.mixed_segments, replace=True)
        families = [config.mixed_families[i] for i in picks]
    elif family in GENERATORS:
        families = [family]
    else:
        raise ConfigError(f"terrain family must be one of {', '.join(TERRAIN_FAMILIES)}; got {family!r}")
    b = CourseBuilder(config.width)
    for fam in families:
        x0 = b.x
        params = GENERATORS[fam](b, difficulty, rng, scale)
        b.course.segments.append(Segment(fam, difficulty, x0, b.x, params))
        b.floor(EXIT)
    b.course.goal_x = b.course.segments[-1].x_end + GOAL_MARGIN
    b.floor(END_PAD)
    if family == "flat":  # one surface, as the identification routine's ground must be; the obstacle
        b.course.boxes = merge_floors(b.course.boxes)  # families keep the floors their recorded episodes ran on
    return b.course


def merge_floors(boxes: list[Box]) -> list[Box]:
    """Runs of level boxes that abut end to end at one height, each as one box: where two
    boxes meet, the engine reports contacts on the seam's internal edges, whose normals push
    the belts sideways and add torque a belt on one surface does not need."""
    out: list[Box] = []
    for box in boxes:
        last = out[-1] if out else None
        if (last is not None and box.pitch == 0.0 and last.pitch == 0.0
                and math.isclose(last.centre[0] + last.half_extents[0], box.centre[0] - box.half_extents[0], abs_tol=1e-9)
                and all(math.isclose(last.centre[i], box.centre[i]) and math.isclose(last.half_extents[i], box.half_extents[i]) for i in (1, 2))):
            x0, x1 = last.centre[0] - last.half_extents[0], box.centre[0] + box.half_extents[0]
            out[-1] = Box((0.5 * (x0 + x1), last.centre[1], last.centre[2]), (0.5 * (x1 - x0), last.half_extents[1], last.half_extents[2]))
        else:
            out.append(box)
    return out
