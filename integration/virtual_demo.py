"""The main job over the virtual CAN bus: the shipped policy through the hardware
layer on the simulator-backed virtual robot, in real time.

The video is rendered after each run from recorded poses (replayed in the same
world), so rendering never disturbs the control loop's timing.  The first course's
telemetry is MCAP by default (hardware/mcap_telemetry.py): the controller's topics, every
CAN frame of the course's log, and from the simulator the course as a scene and the robot's
pose each cycle; or CSV.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pybullet as p

from ..hardware import mcap_telemetry
from ..hardware.controller import FlipperController
from ..hardware.safety import stop_events, stop_message
from ..hardware.virtual import VirtualRobot
from ..policies.learning.episode_mcap import course_boxes
from ..policies.learning.plots import plot_episode_trace
from ..sim.recorder import write_mp4
from .over_can import run_over_can
from .sim_plant import SimPlant


def _recorder(poses: list, every: int) -> Callable[[FlipperController, SimPlant, VirtualRobot], None]:
    def on_cycle(ctl: FlipperController, plant: SimPlant, vr: VirtualRobot) -> None:
        if ctl.cycle_index % every == 0:
            w = plant.world
            pos, orn = p.getBasePositionAndOrientation(w.robot_id, physicsClientId=w.client)
            joints = [s[0] for s in p.getJointStates(w.robot_id, w.flipper_joints, physicsClientId=w.client)]
            poses.append((pos, orn, joints))

    return on_cycle


def _scene_and_pose(path: Path) -> Callable[[FlipperController, SimPlant, VirtualRobot], None]:
    """Into the MCAP telemetry being written at ``path``: the course (stamped at the file's first
    record, so it is there from the start), then the robot's pose (world -> base_link) every
    cycle, at the cycle's time."""
    sent = {"scene": False}

    def on_cycle(ctl: FlipperController, plant: SimPlant, vr: VirtualRobot) -> None:
        writer = mcap_telemetry.recording(path)
        if writer is None:
            return
        w = plant.world
        if not sent["scene"]:
            writer.recorder.scene(writer.wall_time(0.0) if writer.first_time is None else writer.first_time,
                                  course_boxes(plant.env.course), robot=False)
            sent["scene"] = True
        _, orn = p.getBasePositionAndOrientation(w.robot_id, physicsClientId=w.client)
        writer.recorder.pose(writer.wall_time(ctl.reading.time), w.base_frame_position(), orn)

    return on_cycle


def _both(*hooks: Callable[[FlipperController, SimPlant, VirtualRobot], None] | None) -> Callable[[FlipperController, SimPlant, VirtualRobot], None] | None:
    chosen = [h for h in hooks if h is not None]
    if not chosen:
        return None

    def on_cycle(ctl: FlipperController, plant: SimPlant, vr: VirtualRobot) -> None:
        for h in chosen:
            h(ctl, plant, vr)

    return on_cycle


def _replay(plant: SimPlant, poses: list) -> list[np.ndarray]:
    w = plant.world
    frames = []
    for pos, orn, joints in poses:
        p.resetBasePositionAndOrientation(w.robot_id, pos, orn, physicsClientId=w.client)
        for j, q in zip(w.flipper_joints, joints):
            p.resetJointState(w.robot_id, j, q, physicsClientId=w.client)
        frames.append(w.render())
    return frames


TELEMETRY = ("mcap", "csv")


def demo_over_can(spec: str, out: Path, *, seed: int = 1, courses: int = 3, video: bool = True, telemetry: str = "mcap") -> list[dict]:
    """``courses`` mixed courses from ``seed`` over the virtual CAN bus in real time, one summary
    row each; the first course's CAN log, telemetry (``telemetry``: mcap or csv), plot and (with
    ``video``) mp4 go to ``out``."""
    if telemetry not in TELEMETRY:
        raise ValueError(f"demo telemetry must be one of {', '.join(TELEMETRY)}, not {telemetry!r}")
    rows = []
    first_seed = seed
    for k in range(courses):
        seed = first_seed + k
        poses: list = []
        keep = {}
        t0 = time.time()
        tel = out / f"course_{k}_telemetry.{telemetry}" if k == 0 else None
        scene = None
        if tel is not None and telemetry == "mcap":
            mcap_telemetry.include_can_log(tel, out / f"course_{k}.blf", imu_pose=False)  # the simulator knows the pose
            scene = _scene_and_pose(tel)
        rec = run_over_can(
            spec, "mixed", (0.3, 0.7), seed, realtime=True, trace=True, can_log=out / f"course_{k}.blf" if k == 0 else None,
            telemetry=tel,
            on_cycle=_both(_recorder(poses, every=10) if (k == 0 and video) else None, scene),
            keep_plant=keep if (k == 0 and video) else None,
        )
        if k == 0:
            plot_episode_trace(rec, out / "demo_trace.png", title=f"{rec['terrain']} over CAN ({spec}, seed {seed}): "
                               + ("reached the goal" if rec["success"] else "did not reach the goal"))
            if poses:
                write_mp4(_replay(keep["plant"], poses), out / "demo.mp4", 10.0)
        if "plant" in keep:
            keep["plant"].release()
        t = rec["report"]["timing"]
        fr = rec["frames_final"]
        rows.append({
            "course": rec["terrain"],
            "difficulty": rec["difficulty"],
            "success": rec["success"],
            "time_s": rec["time_to_goal"] if rec["success"] else None,
            "max_pitch_deg": float(np.degrees(rec["max_abs_pitch"])),
            "max_roll_deg": float(np.degrees(rec["max_abs_roll"])),
            "jitter_p99_ms": t.get("jitter_p99_ms"),
            "tpdo_rpdo_p99_ms": t.get("latency_p99_ms"),
            "overruns": t.get("overruns"),
            "frames_sent": fr["sent"],
            "frames_received": fr["received"],
            "safety_stop": rec["safety_stopped"],
            "wall_s": round(time.time() - t0, 1),
            "stop_reason": next(map(stop_message, stop_events(rec["report"]["safety"]["events"])), None),  # the first stop
        })
    return rows
