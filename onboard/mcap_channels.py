"""Telemetry topics in MCAP with Foxglove's schemas, the same on the robot and in the simulator.

One recording is one MCAP file; :class:`McapRecorder` has one method per topic, each
stamped with the time it is given (the control cycle's time, in seconds)::

    /imu              flipperctl.Imu (JSON): gyro, specific force, the IMU's roll/pitch/yaw
    /joint_states     foxglove.JointStates: four flippers (position, velocity, effort), two tracks
    /flipper_command  flipperctl.FlipperCommand (JSON): set-points sent, the policy's targets,
                      torque limit, track speeds, the action
    /estimate         flipperctl.Estimate (JSON): the state estimator's roll, pitch (and speed)
    /safety           foxglove.Log: safety state changes, replaced actions, drive state changes
    /can              flipperctl.CanFrames (JSON): every frame on the bus, one message per
                      FRAME_WINDOW of frames (a message per frame would triple the file)
    /course           foxglove.SceneUpdate: the course (boxes, frame ``world``) and the robot
                      (body, tracks and flippers, in its own frames)
    /tf               foxglove.FrameTransforms: world -> base_link, base_link -> each flipper

The robot's pose comes from whoever knows it (the simulator; on the robot only its
attitude is known, from the IMU); the flipper frames follow the measured flipper angles,
so the robot model moves its flippers in Foxglove's 3D panel.  Foxglove has no IMU or
CAN schema: those topics are JSON with a JSON schema of their own.

The foxglove SDK (Rust) does the encoding and the writing; it is imported when a
recorder opens, so importing this module costs nothing.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any


from ..robot import FLIPPER_NAMES, TRACK_NAMES
from ..robot.description import DEFAULT_ROBOT, RobotDescription

WORLD = "world"
BASE = "base_link"

_VEC3 = {"type": "object", "properties": {a: {"type": "number"} for a in "xyz"}}
_NUMS = {"type": "array", "items": {"type": ["number", "null"]}}
SCHEMAS: dict[str, dict[str, Any]] = {
    "flipperctl.Imu": {
        "title": "flipperctl.Imu", "type": "object",
        "description": "IMU reading, body frame: gyro (rad/s), specific force (m/s^2, +g up at rest), the IMU's own orientation (rad)",
        "properties": {"angular_velocity": _VEC3, "linear_acceleration": _VEC3,
                       "orientation_rpy": {"type": "object", "properties": {a: {"type": "number"} for a in ("roll", "pitch", "yaw")}}},
    },
    "flipperctl.FlipperCommand": {
        "title": "flipperctl.FlipperCommand", "type": "object",
        "description": "flippers in " + ", ".join(FLIPPER_NAMES) + " order, tracks " + ", ".join(TRACK_NAMES),
        "properties": {"setpoint": _NUMS, "target": _NUMS, "torque_limit": {"type": "number"}, "track_command": _NUMS,
                       "action": _NUMS, "policy_step": {"type": "boolean"}},
    },
    "flipperctl.Estimate": {
        "title": "flipperctl.Estimate", "type": "object",
        "description": "state estimator output: roll, pitch (rad), forward speed (m/s) where recorded",
        "properties": {"roll": {"type": "number"}, "pitch": {"type": "number"}, "forward_speed": {"type": ["number", "null"]}},
    },
    "flipperctl.CanFrames": {
        "title": "flipperctl.CanFrames", "type": "object",
        "description": "the CAN frames of one time window (FRAME_WINDOW): t, s after the message's log time; "
                       "arbitration id; payload as hex; rx false for frames this node sent",
        "properties": {"frames": {"type": "array", "items": {"type": "object", "properties": {
            "t": {"type": "number"}, "id": {"type": "integer"}, "data": {"type": "string"}, "rx": {"type": "boolean"},
            "extended": {"type": "boolean"}, "remote": {"type": "boolean"}, "error": {"type": "boolean"}}}}},
    },
}
TOPICS = {"/imu": "flipperctl.Imu", "/joint_states": "foxglove.JointStates", "/flipper_command": "flipperctl.FlipperCommand",
          "/estimate": "flipperctl.Estimate", "/safety": "foxglove.Log", "/can": "flipperctl.CanFrames",
          "/course": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransforms"}

LEVELS = ("debug", "info", "warning", "error", "fatal")
FRAME_WINDOW = 0.01  # s of CAN frames per /can message: one control cycle


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _num(v: float) -> float | None:
    """JSON has no NaN: a missing value is null."""
    v = float(v)
    return v if math.isfinite(v) else None


def _nums(values: Iterable[float]) -> list[float | None]:
    vals = values.tolist() if hasattr(values, "tolist") else [float(v) for v in values]  # numpy: one conversion
    return [v if math.isfinite(v) else None for v in vals]


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product of two (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation Rz(yaw) Ry(pitch) Rx(roll) (pybullet's Euler convention)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


class McapRecorder:
    """One MCAP file of the topics in the module docstring.  Any thread may log (the SDK's writer
    locks); the per-topic ``counts`` are for reports and tests.

    ``compression`` is "zstd" (default, smaller files), "lz4" (cheaper chunk flushes) or None;
    ``chunk_size`` bounds the work one message's write can trigger (a chunk is compressed
    when it fills), so a cycle that fills a chunk pays for ``chunk_size`` bytes, not more.
    """

    def __init__(self, path: str | Path, *, robot: RobotDescription = DEFAULT_ROBOT, metadata: dict[str, str] | None = None,
                 compression: str | None = "zstd", chunk_size: int = 256 * 1024) -> None:
        import foxglove
        from foxglove import channels as fc
        from foxglove import messages as fm
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        if compression not in ("zstd", "lz4", None):
            raise ValueError(f"MCAP compression must be 'zstd', 'lz4' or None, not {compression!r}")
        self.path = Path(path)
        if self.path.suffix.lower() != ".mcap":
            raise ValueError(f"MCAP file {self.path}: the suffix must be .mcap")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.robot = robot
        self._m = fm
        self._ctx = ctx = foxglove.Context()
        options = MCAPWriteOptions(
            compression={"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, None: None}[compression],
            chunk_size=chunk_size, compression_threads=0,  # compress in the caller: no extra threads beside the cycle
            profile="")
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=True, context=ctx, writer_options=options)
        self._json = {topic: foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(SCHEMAS[name]).encode()),
                                              message_encoding="json", context=ctx).base
                      for topic, name in TOPICS.items() if name.startswith("flipperctl.")}
        self._joints = fc.JointStatesChannel("/joint_states", context=ctx)
        self._log = fc.LogChannel("/safety", context=ctx)
        self._scene = fc.SceneUpdateChannel("/course", context=ctx)
        self._tf = fc.FrameTransformsChannel("/tf", context=ctx)
        if metadata:
            self._writer.write_metadata("recording", {str(k): str(v) for k, v in metadata.items()})
        self.counts: dict[str, int] = {topic: 0 for topic in TOPICS}
        self.frames = 0  # CAN frames on /can
        self._flipper_frames = [self._flipper_frame(n) for n in FLIPPER_NAMES]
        self.closed = False

    # -- helpers ---------------------------------------------------------------
    def _stamp(self, t: float) -> Any:
        ns = _ns(t)
        return self._m.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def _put_json(self, topic: str, t: float, msg: dict[str, Any]) -> None:
        self._json[topic].log(json.dumps(msg, separators=(",", ":"), allow_nan=False).encode(), _ns(t))
        self.counts[topic] += 1

    def _flipper_frame(self, name: str) -> tuple[str, Any, tuple[float, float, float, float]]:
        m = self._m
        x, y, z = self.robot.flipper_pivot(name)
        yaw = 0.0 if self.robot.flipper_points_forward(name) else math.pi
        return f"{name}_flipper", m.Vector3(x=x, y=y, z=z), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))

    # -- topics ------------------------------------------------------------------
    def imu(self, t: float, gyro: Sequence[float], accel: Sequence[float], rpy: Sequence[float]) -> None:
        g, a, o = _nums(gyro), _nums(accel), _nums(rpy)
        self._put_json("/imu", t, {"angular_velocity": {"x": g[0], "y": g[1], "z": g[2]},
                                   "linear_acceleration": {"x": a[0], "y": a[1], "z": a[2]},
                                   "orientation_rpy": {"roll": o[0], "pitch": o[1], "yaw": o[2]}})

    def joints(self, t: float, flipper_position: Sequence[float], flipper_velocity: Sequence[float], flipper_effort: Sequence[float] | None,
               track_position: Sequence[float] | None = None, track_velocity: Sequence[float] | None = None,
               base_pose: tuple[Sequence[float], Sequence[float]] | None = None) -> None:
        """/joint_states, and on /tf the flipper frames at these angles (with ``base_pose``,
        (position, (x, y, z, w)), world -> base_link in the same message)."""
        m = self._m
        eff = flipper_effort if flipper_effort is not None else [None] * 4
        joints = [m.JointState(name=n, position=float(q), velocity=float(dq), effort=None if e is None else float(e))
                  for n, q, dq, e in zip(FLIPPER_NAMES, flipper_position, flipper_velocity, eff)]
        if track_position is not None and track_velocity is not None:
            joints += [m.JointState(name=f"{n}_track", position=float(x), velocity=float(v)) for n, x, v in zip(TRACK_NAMES, track_position, track_velocity)]
        self._joints.log(m.JointStates(timestamp=self._stamp(t), joints=joints), log_time=_ns(t))
        self.counts["/joint_states"] += 1
        self.flipper_transforms(t, flipper_position, base_pose)

    def command(self, t: float, setpoint: Sequence[float], target: Sequence[float], torque_limit: float,
                track_command: Sequence[float] | None = None, action: Sequence[float] | None = None, policy_step: bool = False) -> None:
        self._put_json("/flipper_command", t, {"setpoint": _nums(setpoint), "target": _nums(target), "torque_limit": _num(torque_limit),
                                               "track_command": _nums(track_command if track_command is not None else ()),
                                               "action": _nums(action if action is not None else ()), "policy_step": bool(policy_step)})

    def estimate(self, t: float, roll: float, pitch: float, forward_speed: float | None = None) -> None:
        self._put_json("/estimate", t, {"roll": _num(roll), "pitch": _num(pitch), "forward_speed": None if forward_speed is None else _num(forward_speed)})

    def log(self, t: float, level: str, message: str, name: str = "safety") -> None:
        """A line on /safety (foxglove.Log); ``level`` is one of LEVELS."""
        if level not in LEVELS:
            raise ValueError(f"log level must be one of {', '.join(LEVELS)}, not {level!r}")
        m = self._m
        lv = {"debug": m.LogLevel.Debug, "info": m.LogLevel.Info, "warning": m.LogLevel.Warning, "error": m.LogLevel.Error, "fatal": m.LogLevel.Fatal}[level]
        self._log.log(m.Log(timestamp=self._stamp(t), level=lv, message=message, name=name), log_time=_ns(t))
        self.counts["/safety"] += 1

    def can_frames(self, frames: Iterable[Any]) -> int:
        """python-can Messages (their ``timestamp`` in s, on the clock of the other topics) onto
        /can, one message per FRAME_WINDOW; returns how many frames were written."""
        n, batch, start = 0, [], None

        def flush() -> None:
            if batch:
                self._put_json("/can", start, {"frames": batch})

        for m in frames:
            t = float(m.timestamp)
            if start is None or t >= start + FRAME_WINDOW or t < start:
                flush()
                batch, start = [], t
            f = {"t": round(t - start, 6), "id": int(m.arbitration_id), "data": bytes(m.data).hex(), "rx": bool(m.is_rx)}
            if m.is_extended_id:
                f["extended"] = True
            if m.is_remote_frame:
                f["remote"] = True
            if m.is_error_frame:
                f["error"] = True
            batch.append(f)
            n += 1
        flush()
        self.frames += n
        return n

    def flipper_transforms(self, t: float, flipper_position: Sequence[float], base_pose: tuple[Sequence[float], Sequence[float]] | None = None) -> None:
        """base_link -> each flipper's frame at the measured angle (about the joint's -y axis)."""
        m = self._m
        stamp = self._stamp(t)
        tfs = [self._base_transform(stamp, *base_pose)] if base_pose is not None else []
        for (frame, pivot, yaw_q), q in zip(self._flipper_frames, flipper_position):
            q = float(q) if math.isfinite(float(q)) else 0.0
            x, y, z, w = quat_multiply(yaw_q, (0.0, -math.sin(q / 2), 0.0, math.cos(q / 2)))
            tfs.append(m.FrameTransform(timestamp=stamp, parent_frame_id=BASE, child_frame_id=frame, translation=pivot,
                                        rotation=m.Quaternion(x=x, y=y, z=z, w=w)))
        self._tf.log(m.FrameTransforms(transforms=tfs), log_time=_ns(t))
        self.counts["/tf"] += 1

    def _base_transform(self, stamp: Any, position: Sequence[float], orientation: Sequence[float]) -> Any:
        m = self._m
        x, y, z, w = (float(v) for v in orientation)
        return m.FrameTransform(timestamp=stamp, parent_frame_id=WORLD, child_frame_id=BASE,
                                translation=m.Vector3(x=float(position[0]), y=float(position[1]), z=float(position[2])),
                                rotation=m.Quaternion(x=x, y=y, z=z, w=w))

    def pose(self, t: float, position: Sequence[float], orientation: Sequence[float]) -> None:
        """world -> base_link: ``position`` (m) and ``orientation`` as an (x, y, z, w) quaternion."""
        self._tf.log(self._m.FrameTransforms(transforms=[self._base_transform(self._stamp(t), position, orientation)]), log_time=_ns(t))
        self.counts["/tf"] += 1

    def scene(self, t: float, boxes: Iterable[tuple[Sequence[float], Sequence[float], float]] = (), *, robot: bool = True) -> None:
        """The course as boxes (centre, half extents, pitch about y) in ``world``, and with
        ``robot`` the robot model in base_link and the flipper frames (published once;
        the frames move it)."""
        m = self._m
        stamp = self._stamp(t)
        entities = []
        cubes = []
        for centre, half, pitch in boxes:
            cubes.append(m.CubePrimitive(
                pose=m.Pose(position=m.Vector3(x=float(centre[0]), y=float(centre[1]), z=float(centre[2])),
                            orientation=m.Quaternion(x=0.0, y=math.sin(pitch / 2), z=0.0, w=math.cos(pitch / 2))),
                size=m.Vector3(x=2 * float(half[0]), y=2 * float(half[1]), z=2 * float(half[2])),
                color=m.Color(r=0.55, g=0.55, b=0.5, a=1.0)))
        if cubes:
            entities.append(m.SceneEntity(timestamp=stamp, frame_id=WORLD, id="course", cubes=cubes))
        if robot:
            entities += self._robot_entities(stamp)
        self._scene.log(m.SceneUpdate(entities=entities), log_time=_ns(t))
        self.counts["/course"] += 1

    def _robot_entities(self, stamp: Any) -> list[Any]:
        m, r = self._m, self.robot
        ident = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

        def cube(x: float, y: float, z: float, sx: float, sy: float, sz: float, rgb: tuple[float, float, float]) -> Any:
            return m.CubePrimitive(pose=m.Pose(position=m.Vector3(x=x, y=y, z=z), orientation=ident),
                                   size=m.Vector3(x=sx, y=sy, z=sz), color=m.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0))

        b, tr, fl = r.body, r.track, r.flipper
        body = [cube(0.0, 0.0, b.z_offset, b.length, b.width, b.height, (0.85, 0.45, 0.1))]
        body += [cube(0.0, s * tr.y_offset, 0.0, tr.length, tr.width, 2 * tr.wheel_radius, (0.15, 0.15, 0.15)) for s in (1, -1)]
        out = [m.SceneEntity(timestamp=stamp, frame_id=BASE, id="robot", frame_locked=True, cubes=body)]
        for frame, _, _ in self._flipper_frames:
            out.append(m.SceneEntity(timestamp=stamp, frame_id=frame, id=frame, frame_locked=True,
                                     cubes=[cube(0.5 * fl.length, 0.0, 0.0, fl.length, fl.width, 2 * fl.tip_radius + 0.03, (0.2, 0.3, 0.8))]))
        return out

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.close()

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Decoders:
    """mcap decoder factory for this package's files: JSON, and protobuf from the schema's
    embedded FileDescriptorSet (what mcap-protobuf-support does, without the extra package)."""

    def decoder_for(self, message_encoding: str, schema: Any) -> Any:
        if message_encoding == "json":
            return lambda data: json.loads(data)
        if message_encoding == "protobuf" and schema is not None and schema.encoding == "protobuf":
            from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            return cls.FromString
        return None


def read_mcap(path: str | Path) -> list[tuple[str, str, int, Any]]:
    """(topic, schema name, log time ns, decoded message) of every message, in log-time order:
    JSON messages as dicts, foxglove ones as protobuf messages.  For tests and offline tools."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[_Decoders()])
        return [(channel.topic, schema.name if schema else "", message.log_time, decoded)
                for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True)]


def foxglove_layout() -> dict[str, Any]:
    """The Foxglove layout shipped as docs/foxglove_layout.json (Layouts -> Import from file):
    the 3D panel with the course and the robot, plots of pitch and roll and of each flipper's
    angle against its set-point, the safety log and its raw messages."""

    def series(path: str, label: str) -> dict[str, Any]:
        return {"value": path, "enabled": True, "timestampMethod": "receiveTime", "label": label}

    def plot(title: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
        return {"paths": paths, "showLegend": True, "legendDisplay": "floating", "showXAxisLabels": True, "showYAxisLabels": True,
                "isSynced": True, "xAxisVal": "timestamp", "sidebarDimension": 240, "foxglovePanelTitle": title}

    flippers = []
    for i, name in enumerate(FLIPPER_NAMES):
        flippers.append(series(f"/joint_states.joints[{i}].position", f"{name} angle"))
        flippers.append(series(f"/flipper_command.setpoint[{i}]", f"{name} set-point"))
    return {
        "configById": {
            "3D!course": {
                "followTf": BASE, "followMode": "follow-position",
                "cameraState": {"distance": 4.0, "perspective": True, "phi": 60.0, "thetaOffset": 60.0, "target": [0, 0, 0],
                                "targetOffset": [0, 0, 0], "targetOrientation": [0, 0, 0, 1], "fovy": 45, "near": 0.01, "far": 500},
                "scene": {"transforms": {"showLabel": False}},
                "transforms": {f"frame:{WORLD}": {"visible": True}},
                "topics": {"/course": {"visible": True}, "/tf": {"visible": True}},
                "layers": {"grid": {"visible": True, "layerId": "foxglove.Grid", "frameId": WORLD, "size": 20, "divisions": 40,
                                    "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
                "foxglovePanelTitle": "Course and robot",
            },
            "Plot!attitude": plot("Pitch and roll (rad)", [
                series("/estimate.pitch", "pitch estimate"), series("/estimate.roll", "roll estimate"),
                series("/imu.orientation_rpy.pitch", "IMU pitch"), series("/imu.orientation_rpy.roll", "IMU roll")]),
            "Plot!flippers": plot("Flipper angles and set-points (rad)", flippers),
            "Plot!torque": plot("Torque limit (N m)", [series("/flipper_command.torque_limit", "torque limit")]),
            "RosOut!safety": {"searchTerms": [], "minLogLevel": 1, "topicToRender": "/safety", "foxglovePanelTitle": "Safety log"},
            "RawMessages!safety": {"topicPath": "/safety", "diffEnabled": False, "diffMethod": "custom", "diffTopicPath": "",
                                   "showFullMessageForDiff": False, "expansion": "all", "foxglovePanelTitle": "Safety events"},
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "direction": "row", "splitPercentage": 45,
            "first": {"direction": "column", "splitPercentage": 65, "first": "3D!course",
                      "second": {"direction": "row", "first": "RosOut!safety", "second": "RawMessages!safety"}},
            "second": {"direction": "column", "splitPercentage": 38, "first": "Plot!attitude",
                       "second": {"direction": "column", "splitPercentage": 72, "first": "Plot!flippers", "second": "Plot!torque"}},
        },
    }
