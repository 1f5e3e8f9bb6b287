"""The main job over the virtual CAN bus: the shipped policy through the hardware
layer on the simulator-backed virtual robot, in real time.

The video is rendered after each run from recorded poses (replayed in the same
world), so rendering never disturbs the control loop's timing.  By default the
virtual robot runs in a process of its own (run_split: ``flipper virtual-robot --plant
sim`` on 127.0.0.1, the controller here over interface ``remote``); run_over_can keeps
both in this process.  The first course's
telemetry is MCAP by default (hardware/mcap_telemetry.py): the controller's topics, every
CAN frame of the course's log, and from the simulator the course as a scene and the robot's
pose each cycle; or CSV.
"""

from __future__ import annotations

import threading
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


COURSE = ("mixed", (0.3, 0.7))  # terrain and difficulty range of the demo's courses
MAX_SECONDS = 60.0


def run_split(spec: str, seed: int, *, can_log: Path | None = None, telemetry: Path | None = None, poses: Path | None = None,
              max_seconds: float = MAX_SECONDS, scene_plant: SimPlant | None = None, robot_dir: Path | None = None) -> dict:
    """One course with the simulator-backed virtual robot in a process of its own (``flipper
    virtual-robot --plant sim``, served on 127.0.0.1) and the controller here, over interface
    ``remote``.  The robot publishes its heightmap and the episode's status over the
    connection; the run ends when the status says the episode is over.  Returns a record with
    run_over_can's fields; ``poses`` receives the robot's poses (JSON) for the video, and
    ``scene_plant`` (the same course, built here) gives the MCAP telemetry its scene; the robot
    process's log and final status go to ``robot_dir`` (default: a temporary folder)."""
    from ..hardware.config import HardwareConfig
    from ..hardware.remote import RemotePerception, link, watch_link
    from ..hardware.timing import RateScheduler, TimingStats
    from ..policies.runtime.registry import resolve
    from .robot_process import RobotProcess

    terrain, difficulty = COURSE
    args = ["--plant", "sim", "--terrain", terrain, "--difficulty", str(difficulty[0]), str(difficulty[1]), "--seed", str(seed)]
    if poses is not None:
        args += ["--record", str(poses)]
    t_wall = time.perf_counter()
    with RobotProcess(*args, workdir=robot_dir) as robot:
        first = robot.status()["episode"]
        cfg = HardwareConfig().with_bus(interface="remote", channel=robot.url).validate()
        lk = link(robot.url)
        ctl = FlipperController(cfg, resolve(spec), perception=RemotePerception(robot.url), speed=first["speed_command"], realtime=True,
                                can_log=can_log, telemetry=telemetry)
        rows: list[dict] = []
        max_pitch = max_roll = 0.0
        ended = threading.Event()
        try:
            ctl.configure()
            ctl.activate()
            watch_link(robot.url, ended, silent_after=2.0)
            counts0 = ctl._frame_counts()
            sched = RateScheduler(cfg.timing.period, cfg.timing.spin)
            ctl.timing = TimingStats(cfg.timing.period)  # the loop only, as run_over_can reports it
            writer = mcap_telemetry.recording(telemetry) if telemetry is not None else None
            if writer is not None and scene_plant is not None:
                writer.recorder.scene(writer.wall_time(0.0) if writer.first_time is None else writer.first_time,
                                      course_boxes(scene_plant.env.course), robot=False)
            seen = None
            cycles, limit = 0, int(round(max_seconds * cfg.timing.cycle_hz))
            while not ended.is_set() and cycles < limit and not ctl.supervisor.stopped:
                sched.wait()
                ctl.step()
                sched.advance()
                cycles += 1
                st = lk.events.get("status")
                if st is None or st is seen or not st.get("started"):
                    continue
                seen = st
                max_pitch, max_roll = max(max_pitch, abs(st["pitch"])), max(max_roll, abs(st["roll"]))
                rows.append({"t": st["time"], "x": st["x"], "pitch": st["pitch"], "roll": st["roll"],
                             "flippers": st["flipper_position"], "action": [float(v) for v in ctl.action]})
                if writer is not None and "base_position" in st:
                    writer.recorder.pose(writer.wall_time(ctl.reading.time), st["base_position"], st["base_orientation"])
            ctl.timing.overruns, ctl.timing.skipped = sched.overruns, sched.skipped
            loop_timing = ctl.timing.report()
            stopped = bool(ctl.supervisor.stopped)
            ctl.deactivate()
            report = ctl.report(time.perf_counter() - t_wall, counts0)
            report["timing"] = loop_timing
            report["safety"]["events"] = [e.as_dict() for e in ctl.supervisor.events]
        finally:
            ctl.cleanup()
        robot.wait(15.0)  # it ends once the episode is over and the controller has gone
    final = robot.final_status() or {}
    robot.cleanup()
    ep = final.get("episode") or lk.events.get("status") or first
    return {
        "seed": seed, "terrain": ep["terrain"], "difficulty": float(ep["difficulty"]), "success": bool(ep["goal_reached"]),
        "time_to_goal": ep["time"] if ep["goal_reached"] else None, "cycles": cycles, "max_abs_pitch": max_pitch, "max_abs_roll": max_roll,
        "tipped": bool(ep["tipped"]), "stuck": bool(ep["stuck"]), "safety_stopped": stopped, "wall_seconds": time.perf_counter() - t_wall,
        "report": report, "frames_final": ctl.stats.as_dict(), "trace": rows, "link": lk.reason,
        "robot_connections": final.get("connections", []),
    }


def _replay_file(plant: SimPlant, path: Path) -> list[np.ndarray]:
    import json

    return _replay(plant, [tuple(pose) for pose in json.loads(path.read_text())["poses"]])


def demo_over_can(spec: str, out: Path, *, seed: int = 1, courses: int = 3, video: bool = True, telemetry: str = "mcap",
                  split: bool = True) -> list[dict]:
    """``courses`` mixed courses from ``seed`` over CAN in real time, one summary row each; the
    first course's CAN log, telemetry (``telemetry``: mcap or csv), plot and (with ``video``) mp4
    go to ``out``.  ``split``: the virtual robot runs in a process of its own, served over
    loopback (run_split); otherwise in this process on the ``virtual`` bus (run_over_can)."""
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
        if split:
            here = SimPlant(COURSE[0], COURSE[1], seed) if k == 0 and (video or scene is not None) else None  # scene and replay
            if here is not None:
                here.keep_open = True
                keep["plant"] = here
            pose_file = out / f"course_{k}_poses.json" if (k == 0 and video) else None
            rec = run_split(spec, seed, can_log=out / f"course_{k}.blf" if k == 0 else None, telemetry=tel, poses=pose_file,
                            scene_plant=here if scene is not None else None, robot_dir=out / f"course_{k}_robot")
            if k == 0 and rec["trace"]:  # no trace: stopped before the episode began
                plot_episode_trace(rec, out / "demo_trace.png", title=f"{rec['terrain']} over CAN, robot in its own process ({spec}, seed {seed}): "
                                   + ("reached the goal" if rec["success"] else "did not reach the goal"))
                if pose_file is not None and pose_file.exists():
                    write_mp4(_replay_file(here, pose_file), out / "demo.mp4", 10.0)
            if here is not None:
                here.release()
            rows.append(_row(rec, t0))
            continue
        rec = run_over_can(
            spec, "mixed", (0.3, 0.7), seed, realtime=True, trace=True, can_log=out / f"course_{k}.blf" if k == 0 else None,
            telemetry=tel,
            on_cycle=_both(_recorder(poses, every=10) if (k == 0 and video) else None, scene),
            keep_plant=keep if (k == 0 and video) else None,
        )
        if k == 0 and rec["trace"]:  # no trace: stopped before the episode began
            plot_episode_trace(rec, out / "demo_trace.png", title=f"{rec['terrain']} over CAN ({spec}, seed {seed}): "
                               + ("reached the goal" if rec["success"] else "did not reach the goal"))
            if poses:
                write_mp4(_replay(keep["plant"], poses), out / "demo.mp4", 10.0)
        if "plant" in keep:
            keep["plant"].release()
        rows.append(_row(rec, t0))
    return rows


def _row(rec: dict, t0: float) -> dict:
    """A course's line of the summary table."""
    t = rec["report"]["timing"]
    fr = rec["frames_final"]
    return {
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
    }
