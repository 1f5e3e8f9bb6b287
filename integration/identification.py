"""Model identification: the robot's parameters from the telemetry of one excitation routine.

``flipper deploy --routine identify`` runs the routine of policies.runtime.routines
on the robot and logs every cycle (``--telemetry run.jsonl``).  :func:`identify`
replays the logged commands (flipper set-points, torque limit, belt speeds) in the
simulator on flat ground and fits the parameters the randomisation spans, one
group at a time on the segments that excite it:

========================  ==========================  ========================================
parameter                 segments                    how
========================  ==========================  ========================================
IMU biases and noise      still                       means and spreads of the readings at rest
flipper torque scale      press                       the torque at which the pressed flippers stall
actuation latency         sweep                       the replay's delay that best fits the flipper angles
mass, centre of mass      lift, lift_front, lift_rear the replay's holding torques (Gauss-Newton)
ground friction           turn                        the replay's belt torques turning on the spot (secant)
========================  ==========================  ========================================

Each fitted value comes with a standard deviation: the spread of the means for the
direct estimates, and for the replay fits the Laplace approximation of the
posterior (the inverse of J^T J / sigma^2 at the optimum, sigma the residual's
noise level).  A parameter whose data leaves it uncertain gets a wide interval,
and the plant file's range with it.

The flipper torque scale is the product of the randomisation's ``compliance``
(the commanded torque limit's calibration) and ``flipper_strength`` (the motor's):
below the motor's rated torque the two act the same, and a flat-ground routine
never needs the rated torque, so the plant file carries the product as the strength.

This module joins the simulator and the hardware layer's log format, so it lives in
integration: neither sim/ nor hardware/ imports it.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..hardware.telemetry import read_telemetry
from ..onboard.config import CYCLE_HZ
from ..onboard.estimation import GRAVITY
from ..policies.runtime.routines import IDENTIFY, Segment, segment_times
from ..robot import DEFAULT_ROBOT, RobotDescription
from ..sim import config as sim_config
from ..sim.config import DEFAULT_RANDOMIZATION, ConfigError, EnvConfig, SensorConfig
from ..sim.terrain import build_course
from ..sim.world import DynamicsSample, TrackedRobotSim


class IdentificationError(ValueError):
    """A log that cannot be identified from, with the reason."""


# Telemetry columns a routine log must have (hardware.controller's record).
_VECTORS = {"q": 4, "tau": 4, "q_setpoint": 4, "track_command": 2, "track_velocity": 2, "track_position": 2,
            "track_torque": 2, "gyro": 3, "accel": 3, "rpy": 3}


@dataclass
class RoutineLog:
    """A routine's telemetry as arrays, one row per cycle from the routine's start."""

    path: Path
    period: float
    cycle: np.ndarray
    armed: np.ndarray
    torque_limit: np.ndarray
    columns: dict[str, np.ndarray]
    routine: tuple[Segment, ...] = IDENTIFY

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get("columns", {})
        if name in cols:
            return cols[name]
        raise AttributeError(name)

    def __len__(self) -> int:
        return len(self.cycle)

    def window(self, names: tuple[str, ...] | str) -> list[tuple[int, int]]:
        """Row ranges [start, stop) of the segments called ``names``."""
        names = (names,) if isinstance(names, str) else names
        rows = []
        for seg, (t0, t1) in zip(self.routine, segment_times(self.routine)):
            if seg.name in names:
                rows.append((int(round(t0 / self.period)), min(len(self), int(round(t1 / self.period)))))
        return rows


def load_log(path: str | Path, routine: tuple[Segment, ...] = IDENTIFY, period: float = 1.0 / CYCLE_HZ) -> RoutineLog:
    """Read a routine's telemetry (.jsonl or .csv) from its first policy step on; checks
    that it covers the routine, with every segment armed and every value finite."""
    path = Path(path)
    if path.suffix.lower() not in (".jsonl", ".csv"):
        raise IdentificationError(f"{path}: give the routine's telemetry as .jsonl or .csv (deploy --telemetry run.jsonl)")
    try:
        rows = read_telemetry(path)
    except (OSError, ValueError) as exc:
        raise IdentificationError(f"{path}: cannot read: {exc}") from exc
    if not rows:
        raise IdentificationError(f"{path}: no records")
    need = ["cycle", "policy_step", "safety", "torque_limit"] + [f"{k}_{i}" for k, n in _VECTORS.items() for i in range(n)]
    missing = [k for k in need if k not in rows[0]]
    if missing:
        raise IdentificationError(f"{path}: not a deploy telemetry file: no column {', '.join(missing[:4])}")
    start = next((i for i, r in enumerate(rows) if _truthy(r["policy_step"])), None)
    if start is None:
        raise IdentificationError(f"{path}: the routine never started (no policy step in the log)")
    rows = rows[start:]
    try:
        cycle = np.array([float(r["cycle"]) for r in rows])
        cols = {k: np.array([[float(r[f"{k}_{i}"]) for i in range(n)] for r in rows]) for k, n in _VECTORS.items()}
        limit = np.array([float(r["torque_limit"]) for r in rows])
    except (TypeError, ValueError) as exc:
        raise IdentificationError(f"{path}: a record has a value that is not a number ({exc})") from exc
    if np.any(np.diff(cycle) != 1):
        bad = int(np.argmax(np.diff(cycle) != 1))
        raise IdentificationError(f"{path}: cycles are not consecutive after cycle {int(cycle[bad])} (records lost or reordered)")
    need_rows = int(round(sum(s.duration for s in routine) / period))
    if len(rows) < need_rows:
        done = len(rows) * period
        seg = next((s.name for s, (t0, t1) in zip(routine, segment_times(routine)) if t1 > done), routine[-1].name)
        raise IdentificationError(f"{path}: the log ends {done:.1f} s into the routine, which lasts {need_rows * period:.1f} s "
                                  f"(segment {seg!r} and after are missing)")
    armed = np.array([r["safety"] == "armed" for r in rows])
    log = RoutineLog(path, period, cycle[:need_rows], armed[:need_rows], limit[:need_rows],
                     {k: v[:need_rows] for k, v in cols.items()}, routine)
    for seg, (a, b) in zip(routine, [(int(round(t0 / period)), int(round(t1 / period))) for t0, t1 in segment_times(routine)]):
        if not log.armed[a:b].all():
            raise IdentificationError(f"{path}: the robot was not armed all through segment {seg.name!r} "
                                      f"({int((~log.armed[a:b]).sum())} cycles stopped): run the routine again")
    for k, v in log.columns.items():
        if not np.all(np.isfinite(v)):
            raise IdentificationError(f"{path}: {k} has values that are not finite (garbage frames?)")
    q_max = math.radians(90.0)
    if np.any(np.abs(log.q) > q_max) or np.any(np.abs(log.gyro) > 20.0) or np.any(np.abs(log.accel) > 16 * GRAVITY):
        raise IdentificationError(f"{path}: readings outside what the sensors measure (garbage frames?)")
    if not np.any(np.abs(np.diff(log.track_command, axis=1)) > 0.05):
        raise IdentificationError(f"{path}: the tracks were never commanded to turn (the turn segments are missing)")
    if not np.any(np.abs(log.track_command.mean(axis=1)) > 0.1):
        raise IdentificationError(f"{path}: the tracks never drove straight (the drive segments are missing)")
    return log


def _truthy(v: Any) -> bool:
    return v is True or v in (1, 1.0, "True", "true", "1")


@dataclass
class PlantParameters:
    """The parameters a replay runs with (the plant file's values)."""

    mass: float = 1.0  # scale of every link mass
    com_x: float = 0.0  # m
    com_y: float = 0.0  # m
    ground_friction: float = 1.0  # scale
    flipper_strength: float = 1.0  # scale of the torque the flippers reach (compliance x strength)
    latency: float = 0.02  # s, actuation latency

    def dynamics(self) -> DynamicsSample:
        return DynamicsSample(mass_scale=self.mass, com_offset=(round(self.com_x, 3), round(self.com_y, 3)),
                              ground_friction=self.ground_friction, flipper_strength=self.flipper_strength)


class Replay:
    """The simulator on flat ground, driven by a log's commands as the virtual robot drives it."""

    def __init__(self, log: RoutineLog, robot: RobotDescription = DEFAULT_ROBOT, config: EnvConfig | None = None) -> None:
        self.log, self.robot = log, robot
        self.config = config or EnvConfig()
        self.world = TrackedRobotSim(robot, self.config.physics, self.config.traction)
        self.dt = self.world.dt
        self.substeps = max(1, int(round(log.period / self.dt)))
        self._course = build_course("flat", 0.0, np.random.default_rng(0), self.config.terrain)
        self._loaded: DynamicsSample | None = None
        self.replays = 0

    def close(self) -> None:
        self.world.close()

    def run(self, params: PlantParameters, start: int, stop: int) -> dict[str, np.ndarray]:
        """Rows ``start`` to ``stop`` replayed from rest at the logged flipper angles of ``start``;
        returns the simulated, noiseless q, tau, gyro, rpy, track_velocity, track_torque for those rows."""
        log, w = self.log, self.world
        dyn = params.dynamics()
        if self._loaded is None or dyn.com_offset != self._loaded.com_offset:
            w.reset_world(self._course, dyn)
        else:
            w.apply_dynamics(dyn)
        self._loaded = dyn
        w.reset_robot(log.q[start])
        latency_steps = max(0, int(round(params.latency / self.dt)) - 1)  # the deploy loop's own cycle is in the log
        queue: deque = deque([(log.q[start], np.zeros(4), float(log.torque_limit[start]), np.zeros(2))] * latency_steps)
        n = stop - start
        out = {k: np.empty((n, m)) for k, m in (("q", 4), ("tau", 4), ("gyro", 3), ("rpy", 3), ("track_velocity", 2), ("track_torque", 2))}
        prev = log.q_setpoint[max(start - 1, 0)]
        for i in range(n):
            k = start + i - 1  # the plant steps at SYNC k on the set-points written in cycle k - 1
            sp = log.q_setpoint[max(k, start)]
            queue.append((sp, (sp - prev) / log.period, float(log.torque_limit[max(k, start)]), log.track_command[max(k, start)]))
            prev = sp
            pos, vel, limit, tracks = queue.popleft()
            for _ in range(self.substeps):
                w.set_flipper_setpoints(pos.tolist(), vel.tolist(), float(limit))
                w.set_track_speeds(float(tracks[0]), float(tracks[1]))
                w.step()
            st = w.true_state()
            rot = np.array(w.rotation())
            out["q"][i] = st.flipper_position
            out["tau"][i] = st.flipper_torque
            out["gyro"][i] = rot.T @ st.angular_velocity
            out["rpy"][i] = st.rpy
            out["track_velocity"][i] = st.track_velocity
            out["track_torque"][i] = st.track_torque
        self.replays += 1
        return out


# Nominal noise levels of the readings the fits compare (sim/config.py's SensorConfig).
_SENSORS = SensorConfig()
STALL_OFFSET = math.radians(6.0)  # rad: a pressed flipper this far short of its set-point has stalled
SETTLED = 0.5  # the fits compare the second half of each holding segment, once the robot has settled


@dataclass
class Estimate:
    """One identified parameter: value, standard deviation and how it was found."""

    value: float
    std: float
    method: str

    def interval(self, k: float = 2.0) -> tuple[float, float]:
        return (self.value - k * self.std, self.value + k * self.std)


@dataclass
class Identification:
    """What :func:`identify` found, with the fit's residuals under the nominal and the fitted model."""

    log: str
    estimates: dict[str, Estimate]
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    noise: dict[str, float]  # measured standard deviations at rest
    residual_nominal: dict[str, float]  # RMS of (replay - log) per channel, nominal parameters
    residual_fitted: dict[str, float]
    noise_floor: dict[str, float]  # the same channels' noise standard deviation
    replays: int = 0
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "log": self.log,
            "parameters": {k: {"value": v.value, "std": v.std, "method": v.method} for k, v in self.estimates.items()},
            "gyro_bias": self.gyro_bias.tolist(), "accel_bias": self.accel_bias.tolist(), "noise": self.noise,
            "residual_nominal": self.residual_nominal, "residual_fitted": self.residual_fitted, "noise_floor": self.noise_floor,
            "replays": self.replays, "seconds": self.seconds, "notes": self.notes,
        }


def _rows(log: RoutineLog, name: str, settled: float = SETTLED) -> list[tuple[int, int]]:
    return [(a + int(settled * (b - a)), b) for a, b in log.window(name)]


def imu_at_rest(log: RoutineLog) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Gyro and accelerometer biases and the readings' noise from the still segment: at rest
    the gyro reads its bias and the accelerometer gravity in the body frame plus its bias."""
    (a, b), = _rows(log, "still", 0.2)
    gyro, accel, rpy, tau = log.gyro[a:b], log.accel[a:b], log.rpy[a:b], log.tau[a:b]
    roll, pitch = rpy[:, 0], rpy[:, 1]
    gravity = GRAVITY * np.column_stack([-np.sin(pitch), np.sin(roll) * np.cos(pitch), np.cos(roll) * np.cos(pitch)])
    accel_bias = (accel - gravity).mean(axis=0)
    noise = {"gyro": float(gyro.std(axis=0).mean()), "accel": float((accel - gravity).std(axis=0).mean()),
             "torque": float(tau.std(axis=0).mean()), "encoder": float(log.q[a:b].std(axis=0).mean())}
    return gyro.mean(axis=0), accel_bias, noise


def torque_scale(log: RoutineLog) -> Estimate:
    """The torque the pressed flippers stall at over the commanded torque limit."""
    ratios = []
    for a, b in _rows(log, "press"):
        stalled = np.abs(log.q_setpoint[a:b] - log.q[a:b]) > STALL_OFFSET
        limit = log.torque_limit[a:b, None]
        r = np.abs(log.tau[a:b]) / limit
        ratios.extend(r[stalled].tolist())
    if len(ratios) < 50:
        raise IdentificationError(f"{log.path}: the pressed flippers never stalled on the ground: the press segments "
                                  "need the robot on flat ground with its flippers free to touch it")
    r = np.asarray(ratios)
    return Estimate(float(r.mean()), float(r.std() / math.sqrt(len(r) / 25.0)), "stall torque / torque limit (press)")


def _blocks(log: RoutineLog, names: tuple[str, ...]) -> list[tuple[int, int]]:
    """Rows of each run of consecutive segments named in ``names``, from the start of the
    rest segment before it: a stretch that starts with the robot at rest, where a replay
    can start."""
    times, out, i = segment_times(log.routine), [], 0
    segs = log.routine
    while i < len(segs):
        if segs[i].name in names:
            j = i
            while j + 1 < len(segs) and segs[j + 1].name in names:
                j += 1
            first = i - 1 if i > 0 and segs[i - 1].name in ("rest", "still") else i
            out.append((int(round(times[first][0] / log.period)), min(len(log), int(round(times[j][1] / log.period)))))
            i = j + 1
        else:
            i += 1
    return out


def _sweep_replay(log: RoutineLog) -> tuple[int, int, int]:
    """The sweep's rows [a, b) and the row its replay starts from: one second of the still
    segment before it, so the replay has settled when the steps begin."""
    (a, b), = log.window("sweep")
    return a - int(round(1.0 / log.period)), a, b


def fit_latency(log: RoutineLog, replay: Replay, params: PlantParameters, steps: int = 16) -> Estimate:
    """The actuation latency whose replay of the sweep best fits the logged flipper angles:
    a search over whole physics steps (the simulator's latency resolution)."""
    start, a, b = _sweep_replay(log)
    cost: dict[int, float] = {}

    def sse(k: int) -> float:
        if k not in cost:
            p = PlantParameters(**{**params.__dict__, "latency": (k + 1) * replay.dt})
            sim = replay.run(p, start, b)
            cost[k] = float(np.sum((sim["q"][a - start:] - log.q[a:b]) ** 2))
        return cost[k]

    lo, hi = 0, steps - 1
    while hi - lo > 2:  # ternary search: the misfit is unimodal in the delay
        m1, m2 = lo + (hi - lo) // 3, hi - (hi - lo) // 3
        if sse(m1) <= sse(m2):
            hi = m2
        else:
            lo = m1
    best = min(range(lo, hi + 1), key=sse)
    # Curvature of the misfit around the best delay -> a standard deviation (Laplace).
    sigma2 = max(cost[best] / ((b - a) * 4), 1e-12)
    nb = [k for k in (best - 1, best + 1) if 0 <= k < steps]
    curv = np.mean([(sse(k) - cost[best]) for k in nb]) / replay.dt ** 2 if nb else 0.0
    std = math.sqrt(2.0 * sigma2 / curv) if curv > 0 else replay.dt
    return Estimate((best + 1) * replay.dt, max(std, replay.dt / math.sqrt(12.0)), "replay of the sweep, best whole-step delay")


_GN_STEPS = {"mass": 0.05, "com_x": 0.01, "com_y": 0.01}
_GN_TRUST = {"mass": 0.1, "com_x": 0.015, "com_y": 0.015}
_GN_BOUNDS = {"mass": (0.5, 2.0), "com_x": (-0.1, 0.1), "com_y": (-0.1, 0.1), "ground_friction": (0.4, 1.6)}


FEATURE_STD = 0.5  # N m: replays at the true parameters differ from the log's holding torques by about this much
LIFTS = ("lift", "lift_front", "lift_rear")
COM_X_STARTS = (-0.03, 0.0, 0.03)  # m: where the centre-of-mass fit may start along x
TURN_CHANNEL = "belt torque means (turn), N m"
# Relative standard deviation the friction fit keeps at least: on the shipped plants its replays
# agree to 1% while missing the true friction by up to 16% (`flipper bench identify`), the
# error of the replayed load spread, which no spread between replays shows.
FRICTION_MODEL_ERROR = 0.08
TURN_TORQUE_STD = 0.2  # N m: replays of the routine from its start and from its lifts differ by about this much in the turn


class _HoldingTorques:
    """Each flipper's mean torque over the settled part of the segments ``names``, replayed
    minus logged, over FEATURE_STD.  Means, not samples: a replay from rest does not retrace
    the log's transients (the turn onto the tips, stick-slip), but settles where it does."""

    def __init__(self, log: RoutineLog, replay: Replay, names: tuple[str, ...]) -> None:
        self.log, self.replay = log, replay
        self.blocks = _blocks(log, names)
        self.rows = [r for n in names for r in _rows(log, n)]
        self.logged = np.array([log.tau[a:b].mean(axis=0) for a, b in self.rows])

    def simulate(self, p: PlantParameters) -> np.ndarray:
        out = np.full_like(self.logged, np.nan)
        for s0, s1 in self.blocks:
            sim = self.replay.run(p, s0, s1)
            for i, (a, b) in enumerate(self.rows):
                if s0 <= a and b <= s1:
                    out[i] = sim["tau"][a - s0:b - s0].mean(axis=0)
        return out

    def __call__(self, p: PlantParameters) -> np.ndarray:
        return ((self.simulate(p) - self.logged) / FEATURE_STD).ravel()


ROBUST_SCALE = 1.0  # residuals (in FEATURE_STD) beyond this count less and less (Cauchy loss)


def robust_cost(r: np.ndarray) -> float:
    """Cauchy loss: a feature at a threshold (a press that lifts the robot in the log and
    stalls in the replay, or the other way) cannot drag the fit."""
    return float(np.sum(ROBUST_SCALE ** 2 * np.log1p((r / ROBUST_SCALE) ** 2)))


def _weights(r: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + (r / ROBUST_SCALE) ** 2)


def _gauss_newton(res: _HoldingTorques, p: PlantParameters, names: tuple[str, ...], iterations: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on ``names`` from ``p`` with the Cauchy loss (iteratively
    reweighted), a trust step per parameter at most; returns the values and their covariance."""
    x = np.array([getattr(p, k) for k in names], dtype=float)
    h = np.array([_GN_STEPS[k] for k in names])
    trust = np.array([_GN_TRUST[k] for k in names])
    lo, hi = np.array([_GN_BOUNDS[k][0] for k in names]), np.array([_GN_BOUNDS[k][1] for k in names])

    def at(v: np.ndarray) -> PlantParameters:
        return PlantParameters(**{**p.__dict__, **dict(zip(names, v.tolist()))})

    def jacobian(x: np.ndarray, r: np.ndarray) -> np.ndarray:
        J = np.zeros((len(r), len(x)))
        for j in range(len(x)):
            step = np.zeros_like(x)
            step[j] = h[j]
            J[:, j] = (res(at(x + step)) - r) / h[j]
        return J

    r = res(at(x))
    lam = 1e-3
    for _ in range(iterations):
        J = jacobian(x, r)
        w = np.sqrt(_weights(r))
        Jw, rw = J * w[:, None], r * w
        JtJ, g = Jw.T @ Jw, Jw.T @ rw
        improved = False
        while lam <= 1e4:
            dx = -np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ) + 1e-9), g)
            dx *= min(1.0, float(np.min(trust / np.maximum(np.abs(dx), 1e-12))))
            xn = np.clip(x + dx, lo, hi)
            rn = res(at(xn))
            if robust_cost(rn) < robust_cost(r):
                x, r, lam, improved = xn, rn, lam / 3.0, True
                break
            lam *= 10.0
        if not improved or np.all(np.abs(dx) < 0.1 * h):
            break
    J, w = jacobian(x, r), _weights(r)
    s2 = float(np.sum(w * r ** 2)) / max(1, len(r) - len(x))  # the misfit's own noise level
    return x, s2 * np.linalg.pinv((J * w[:, None]).T @ J)


def fit_body(log: RoutineLog, replay: Replay, params: PlantParameters) -> tuple[PlantParameters, dict[str, Estimate]]:
    """Mass and centre of mass by Gauss-Newton on the settled holding torques (lifted robot,
    pressed flippers) at ``params``' ground friction."""
    holds = _HoldingTorques(log, replay, LIFTS + ("press",))
    lifted = [i for i, (a, _) in enumerate(holds.rows) if any(a0 <= a < b0 for a0, b0 in log.window(LIFTS))]
    p = PlantParameters(**params.__dict__)
    # The lifted robot's holding torques grow with its weight: the first guess of the mass
    # scales the start's by the logged over the replayed sum (the fit starts near its basin).
    p.mass = float(np.clip(p.mass * holds.logged[lifted].sum() / holds.simulate(p)[lifted].sum(), *_GN_BOUNDS["mass"]))
    # The misfit has local minima along x (a press at the lift threshold flips side as the
    # centre of mass moves): Gauss-Newton starts from the best of a few points along it.
    p.com_x = min(COM_X_STARTS, key=lambda cx: robust_cost(holds(PlantParameters(**{**p.__dict__, "com_x": cx}))))
    body = ("mass", "com_x", "com_y")
    x, cov = _gauss_newton(holds, p, body, iterations=3)
    p = PlantParameters(**{**p.__dict__, **dict(zip(body, x.tolist()))})
    est = {k: Estimate(float(x[i]), float(math.sqrt(max(cov[i, i], 0.0))), "replayed holding torques (lift, press), Gauss-Newton")
           for i, k in enumerate(body)}
    return p, est


def _turn_torques(log: RoutineLog, tq: np.ndarray, rows: list[tuple[int, int]], offset: int = 0) -> np.ndarray:
    """Per stretch of ``rows``: the mean belt torque resisting the turn, (right - left) / 2 in
    the direction the belts turn (N m)."""
    out = []
    for a, b in rows:
        sign = np.sign(np.mean(log.track_command[a:b, 1] - log.track_command[a:b, 0]))
        out.append(sign * float(np.mean(tq[a - offset:b - offset, 1] - tq[a - offset:b - offset, 0])) / 2.0)
    return np.array(out)


def fit_friction(log: RoutineLog, replay: Replay, params: PlantParameters, iterations: int = 3) -> Estimate:
    """Ground friction from the belts' torques turning on the spot: there the belts slide
    sideways over the ground and the torque each motor needs is friction times the weight it
    carries, at any yaw rate, so the settled torque is close to proportional to the friction
    scale; secant steps on the replay's make it exact.

    How the engine spreads the weight along a rigid track on rigid ground is not unique and
    depends on what the robot did before (a replay of the turn alone, from rest, spreads it
    evenly; the robot turns after lifts and drives): the replay runs the routine's history,
    from its start and from the lifts, the estimate is the mean of the frictions each
    implies, and its standard deviation their spread (and that of the halves of each turn)."""
    halves = [(a + int(f0 * (b - a)), a + int(f1 * (b - a))) for a, b in log.window("turn") for f0, f1 in ((0.5, 0.75), (0.75, 1.0))]
    logged = _turn_torques(log, log.track_torque, halves)
    if not np.all(logged > 0.05):
        raise IdentificationError(f"{log.path}: the belts' torques do not resist the turns (track_torque reads "
                                  f"{np.round(logged, 2).tolist()} N m): check the track drives' torque readings")
    (t0, t1), = _blocks(log, ("turn",))
    starts = sorted({0, _blocks(log, LIFTS)[0][0]})

    def implied(mu: float, start: int) -> np.ndarray:
        """The frictions the logged torques imply at the replay's torques for friction ``mu``."""
        tq = replay.run(PlantParameters(**{**params.__dict__, "ground_friction": mu}), start, t1)["track_torque"]
        simulated = _turn_torques(log, tq, halves, offset=start)
        if not np.all(simulated > 0.05):  # the replayed robot did not turn on its belts (off the ground, on its tips)
            raise IdentificationError(f"{log.path}: the replay at the fitted mass and centre of mass does not turn on its belts "
                                      f"(belt torques {np.round(simulated, 2).tolist()} N m): the friction cannot be fitted")
        return mu * logged / simulated

    lo, hi = _GN_BOUNDS["ground_friction"]
    per_start = []
    for start in starts:
        mu = params.ground_friction
        for _ in range(iterations):
            ratios = implied(mu, start)
            new = float(np.clip(np.mean(ratios), lo, hi))
            done = abs(new - mu) < 1e-3
            mu = new
            if done:
                break
        per_start.append(ratios)
    values = np.array([np.mean(r) for r in per_start])
    spread = np.concatenate(per_start)
    value = float(np.clip(values.mean(), lo, hi))
    std = float(max(np.std(values, ddof=1) if len(values) > 1 else 0.0, np.std(spread, ddof=1) / math.sqrt(len(spread)),
                    FRICTION_MODEL_ERROR * value))
    return Estimate(value, std, f"replayed belt torques turning on the spot, secant, from {len(starts)} points of the routine")


def _rms(log: RoutineLog, replay: Replay, p: PlantParameters) -> dict[str, float]:
    """RMS of replay minus log: flipper angles over the sweep, holding torques' means."""
    start, a, b = _sweep_replay(log)
    sim = replay.run(p, start, b)
    out = {"flipper angle (sweep), rad": float(np.sqrt(np.mean((sim["q"][a - start:] - log.q[a:b]) ** 2)))}
    for label, names in (("holding torque means (lift), N m", LIFTS), ("holding torque means (press), N m", ("press",))):
        holds = _HoldingTorques(log, replay, names)
        out[label] = float(np.sqrt(np.mean((holds.simulate(p) - holds.logged) ** 2)))
    halves = _rows(log, "turn")
    (s0, _), ((_, s1),) = _blocks(log, LIFTS)[0], _blocks(log, ("turn",))  # the turn after the routine's history, as fit_friction
    sim = _turn_torques(log, replay.run(p, s0, s1)["track_torque"], halves, offset=s0)
    out[TURN_CHANNEL] = float(np.sqrt(np.mean((sim - _turn_torques(log, log.track_torque, halves)) ** 2)))
    return out


def identify(path: str | Path, robot: RobotDescription = DEFAULT_ROBOT) -> Identification:
    """Fit the plant's parameters to the routine log at ``path`` (see the module docstring)."""
    started = time.perf_counter()
    log = load_log(path)
    gyro_bias, accel_bias, noise = imu_at_rest(log)
    replay = Replay(log, robot)
    try:
        est = {"flipper_strength": torque_scale(log)}
        p = PlantParameters(flipper_strength=est["flipper_strength"].value)
        est["latency"] = fit_latency(log, replay, p)
        p.latency = est["latency"].value
        # The body on its flippers first (nominal friction: the holding torques hardly feel
        # it), then the friction at the fitted mass (the turn's torques carry the weight).
        p, body = fit_body(log, replay, p)
        est.update(body)
        est["ground_friction"] = fit_friction(log, replay, p)
        p.ground_friction = est["ground_friction"].value
        floor = {"flipper angle (sweep), rad": max(noise["encoder"], _SENSORS.flipper_encoder_noise), "holding torque means (lift), N m": FEATURE_STD,
                 "holding torque means (press), N m": FEATURE_STD, TURN_CHANNEL: TURN_TORQUE_STD}
        nominal = _rms(log, replay, PlantParameters())
        fitted = _rms(log, replay, p)
    finally:
        replay.close()
    ident = Identification(str(path), est, gyro_bias, accel_bias, noise, nominal, fitted, floor, replays=replay.replays)
    for name, e in est.items():
        bounds = _GN_BOUNDS.get(name)
        if bounds is not None and min(abs(e.value - b) for b in bounds) < 1e-6:
            ident.notes.append(f"{name} stopped at the bound of its search ({e.value:g}): the model cannot explain the log there")
    for ch, value in fitted.items():
        if value > 2.0 * floor[ch]:
            ident.notes.append(f"{ch}: the fitted residual {value:.3g} is more than twice the noise level {floor[ch]:.3g}")
    ident.seconds = time.perf_counter() - started
    return ident


def load_plant(path: str | Path) -> dict[str, Any]:
    """A plant file (an EnvConfig TOML fragment; a path or a shipped plant's name) as the dict
    FlipperEnv takes, checked."""
    try:
        return sim_config.load_plant(path)
    except (OSError, ConfigError) as exc:
        raise IdentificationError(f"{path}: cannot read the plant file: {exc}") from exc


def record_routine(plant: str | Path | dict[str, Any], telemetry: str | Path, seed: int = 0) -> dict[str, Any]:
    """Run the identification routine on the virtual robot (lockstep, over the virtual CAN bus)
    with the simulator as its plant, configured by ``plant`` (a plant file or its dict), on
    flat ground; log to ``telemetry``.  Returns the plant's true parameters."""
    from ..hardware.config import HardwareConfig
    from ..hardware.deploy import deploy
    from ..policies.runtime.routines import RoutineOperator, RoutinePolicy, duration
    from .sim_plant import SimPlant

    config = load_plant(plant) if not isinstance(plant, dict) else plant
    sim = SimPlant("flat", 0.0, seed, config=config)
    s = sim.env.sample
    truth = {"mass": s.dynamics.mass_scale, "com_x": s.dynamics.com_offset[0], "com_y": s.dynamics.com_offset[1],
             "ground_friction": s.dynamics.ground_friction, "flipper_strength": s.dynamics.flipper_strength * s.compliance_scale,
             "latency": s.latency, "gyro_bias": s.noise.gyro_bias.tolist(), "accel_bias": s.noise.accel_bias.tolist()}
    report = deploy(HardwareConfig(), RoutinePolicy(), operator=RoutineOperator(), duration=duration(IDENTIFY) + 2.0,
                    telemetry=telemetry, robot_mode="lockstep", plant=sim, realtime=False)
    if not report["ok"]:
        raise IdentificationError(f"the routine was stopped on the virtual robot: {report['safety']['events']}")
    return truth


PLANT_HEADER = "# Identified by `flipper identify` from {log}.\n# Ranges: the estimate +- 2 standard deviations; sim, eval and train take this file with --plant.\n"


def plant_toml(ident: Identification, base: str | Path | None = None) -> str:
    """The identified plant as an EnvConfig TOML fragment: each fitted term's range is its
    value +- 2 standard deviations, the centre of mass goes in ``com_centre``, the IMU
    biases set the sensor bias scale.  The terms it did not fit keep ``base``'s ranges (a
    plant file) or the training defaults."""
    base_terms = dict(DEFAULT_RANDOMIZATION)
    if base is not None:
        base_terms.update({k: tuple(v) for k, v in load_plant(base).get("randomization", {}).get("terms", {}).items()})
    e = ident.estimates

    def rng(name: str, low: float = 1e-3) -> tuple[float, float]:
        a, b = e[name].interval()
        return (round(max(a, low), 4), round(max(b, low), 4))

    com_std = max(e["com_x"].std, e["com_y"].std)
    terms = {**base_terms, "mass": rng("mass"), "ground_friction": rng("ground_friction"),
             "flipper_strength": rng("flipper_strength"), "compliance": (1.0, 1.0), "latency": rng("latency", 0.0),
             "com": (round(-2 * com_std, 4), round(2 * com_std, 4)), "imu_bias": (1.0, 1.0)}
    lines = [PLANT_HEADER.format(log=Path(ident.log).name), "[randomization]",
             f"com_centre = [{e['com_x'].value:.4f}, {e['com_y'].value:.4f}]", "", "[randomization.terms]"]
    lines += [f"{k} = [{v[0]:.6g}, {v[1]:.6g}]" for k, v in terms.items()]
    lines += ["", "[sensors]  # bias bounds: the identified biases' largest axis",
              f"gyro_bias = {max(float(np.abs(ident.gyro_bias).max()), 1e-6):.6g}",
              f"accel_bias = {max(float(np.abs(ident.accel_bias).max()), 1e-6):.6g}",
              f"gyro_noise = {ident.noise['gyro']:.6g}", f"accel_noise = {ident.noise['accel']:.6g}"]
    return "\n".join(lines) + "\n"
