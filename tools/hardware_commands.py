"""`flipper deploy` and `flipper virtual-robot`.

Wire into the main CLI with ``register(subparsers)``; every subcommand sets
``func`` (``args.func(args) -> int`` exit status).  Standalone:
``python -m flipperctl.tools.hardware_commands deploy --help``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

DEPLOY_EPILOG = """\
examples:
  flipper deploy --policy hold --duration 10                      # virtual robot, in-process
  flipper deploy --policy runs/best/policy --interface socketcan --channel can0 --log run.blf --telemetry run.csv
  flipper deploy --policy sweep --duration 30 --json report.json --log run.asc

exit status: 0 ran and stopped cleanly; 1 the safety supervisor stopped the robot;
2 bring-up or configuration failed; 3 the connection to a virtual robot in another process
was lost (--interface remote; the message says how).  Ctrl-C (SIGINT) or SIGTERM ends the run with a
controlled stop (tracks ramp down, flippers hold, drives disabled)."""

VIRTUAL_EPILOG = """\
The robot serves its bus over loopback only (127.0.0.1; python-can-remote's websocket
bridge, python-can interface `remote`); a controller in another process connects by
configuration alone, as it connects to socketcan on the robot:
  flipper virtual-robot --port 54701 &
  flipper deploy --interface remote --channel ws://127.0.0.1:54701/ --policy hold --duration 10
  flipper virtual-robot --plant sim --terrain mixed --seed 3 --port 54701 &   # ends with the episode
  flipper deploy --interface remote --channel ws://127.0.0.1:54701/ --policy shipped
With --plant sim the robot also publishes its heightmap and the episode's status over the
same connection: deploy uses the heightmap and stops at the end of the episode (goal,
tip-over, stuck); the robot then exits. GET http://127.0.0.1:PORT/status shows the
drives, the episode and the frames each connection carried.
--no-serve puts the robot on --interface/--channel instead (e.g. socketcan vcan0)."""


def _common_bus_options(p: argparse.ArgumentParser, default_interface: str = "virtual") -> None:
    g = p.add_argument_group("CAN bus")
    g.add_argument("--interface", default=default_interface,
                   help=f"python-can interface name: socketcan on the robot, virtual in-process (default: {default_interface})")
    g.add_argument("--channel", default="flipper0", help="python-can channel, e.g. can0 for socketcan (default: flipper0)")
    g.add_argument("--bitrate", type=int, default=1_000_000,
                   help="bit/s; socketcan takes the bitrate from `ip link` and ignores this (default: 1000000)")
    g.add_argument("--config", type=Path, metavar="JSON",
                   help='hardware configuration overrides as nested JSON, e.g. {"nodes": {"imu": 11}, "timing": {"heartbeat_period": 0.05}}; '
                        "--interface/--channel/--bitrate win over the file")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-v info, -vv debug)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `deploy` and `virtual-robot` subcommands to a subparsers object."""
    d = subparsers.add_parser(
        "deploy", help="run a policy on the robot (or the virtual robot) over CAN",
        description="Run a flipper policy on the robot over CANopen: configure the drives and the IMU, enable the "
                    "drives, run the control loop at the cycle rate (the policy at its control rate), then stop and "
                    "disable everything. Reports period jitter, overruns, TPDO-to-RPDO latency, bus load and every "
                    "safety event.",
        epilog=DEPLOY_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument("--policy", default="hold", metavar="NAME|PATH",
                   help="an exported policy folder, or a name: hold (keep the flippers where they are), sweep (slow sine "
                        "on all flippers), baseline, baseline-belly-push (the hand-made rules) or a shipped policy "
                        "(shipped, shipped-td3, ...) (default: hold)")
    _common_bus_options(d)
    d.add_argument("--routine", choices=("identify",), default=None,
                   help="run a scripted excitation routine instead of a policy (identify: the routine `flipper identify` fits; "
                        "flat ground, about 2 x 2 m free, under two minutes)")
    d.add_argument("--duration", type=float, metavar="S",
                   help="seconds to run; default: until Ctrl-C / SIGTERM (10 s with the in-process virtual robot)")
    d.add_argument("--speed", type=float, default=0.0, metavar="M/S",
                   help="operator forward speed for the tracks, with heading hold as in the simulator (default: 0, tracks still)")
    d.add_argument("--log", type=Path, metavar="FILE",
                   help="record every CAN frame sent and received; the format follows the suffix: .blf, .asc, .log (candump), "
                        ".csv, .trc, .mf4 (python-can writers; readable by can_logconvert and cantools)")
    d.add_argument("--telemetry", type=Path, metavar="FILE",
                   help="one record per cycle of states and commands: .mcap (Foxglove's schemas, with every CAN frame; "
                        "docs/deploy.md), .csv or .jsonl")
    d.add_argument("--json", type=Path, metavar="OUT", help="write the run report (timing, bus, safety events) as JSON")
    d.add_argument("--link-timeout", type=float, default=1.0, metavar="S",
                   help="with --interface remote: end the run when the virtual robot has sent nothing for this long (default: 1)")
    vr = d.add_mutually_exclusive_group()
    vr.add_argument("--virtual-robot", dest="virtual_robot", action="store_true", default=None,
                    help="start the virtual robot in this process on the same channel (default when --interface virtual)")
    vr.add_argument("--no-virtual-robot", dest="virtual_robot", action="store_false",
                    help="do not start it: real devices, or a virtual robot in another process (default with --interface remote)")
    d.add_argument("--robot-mode", choices=("realtime", "lockstep"), default="realtime",
                   help="clock of the in-process virtual robot's plant: realtime advances with the wall clock, lockstep one "
                        "cycle per SYNC (default: realtime)")
    d.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the loop under SCHED_FIFO priority N (1-99; needs CAP_SYS_NICE); 0 keeps normal scheduling (default: 0)")
    g = d.add_argument_group("plant of the in-process virtual robot")
    g.add_argument("--plant", choices=("numpy", "sim"), default="numpy",
                   help="numpy: simple joint and track dynamics; sim: the pybullet simulator on a course, with its heightmap "
                        "as the perception source (the run ends at the goal, a tip-over or when stuck) (default: numpy)")
    g.add_argument("--terrain", default=None, help="with --plant sim: terrain family (default: mixed; flat with --routine)")
    g.add_argument("--difficulty", type=float, nargs=2, default=(0.0, 1.0), metavar=("LOW", "HIGH"), help="with --plant sim: difficulty range (default: 0 1)")
    g.add_argument("--seed", type=int, default=0, help="with --plant sim: course seed, as in `flipper eval` (default: 0)")
    g.add_argument("--plant-file", metavar="TOML", help="with --plant sim: the plant's dynamics and sensors (a plant file, or a shipped plant by name: nominal, shifted, ...)")
    d.set_defaults(func=deploy_main)

    v = subparsers.add_parser(
        "virtual-robot", help="serve the virtual robot (CiA 402 drives + IMU) to other processes over loopback",
        description="Start six virtual CiA 402 drives and a virtual IMU, backed by the numpy plant or the simulator, and serve "
                    "their CAN bus on 127.0.0.1 until Ctrl-C, --duration or the end of the simulated episode.",
        epilog=VIRTUAL_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common_bus_options(v)
    v.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1; 0 picks a free one and prints it (default: 0)")
    v.add_argument("--port-file", type=Path, metavar="FILE", help="write the URL to connect to here once serving")
    v.add_argument("--status-file", type=Path, metavar="FILE", help="write the final status (episode, drives, frames per connection) here as JSON")
    v.add_argument("--no-serve", dest="serve", action="store_false",
                   help="no bridge: put the devices on --interface/--channel (a kernel bus such as socketcan vcan0)")
    v.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime",
                   help="plant clock: realtime (wall clock) or lockstep (one cycle per SYNC) (default: realtime)")
    v.add_argument("--duration", type=float, metavar="S", help="seconds to run (default: until Ctrl-C / SIGTERM, or the episode's end)")
    v.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the devices under SCHED_FIFO priority N (1-99; needs CAP_SYS_NICE), as drives run on processors of their own; 0 keeps normal scheduling (default: 0)")
    g = v.add_argument_group("plant")
    g.add_argument("--plant", choices=("numpy", "sim"), default="numpy",
                   help="numpy: simple joint and track dynamics; sim: the pybullet simulator on a course (default: numpy)")
    g.add_argument("--terrain", default="mixed", help="with --plant sim: terrain family (default: mixed)")
    g.add_argument("--difficulty", type=float, nargs=2, default=(0.0, 1.0), metavar=("LOW", "HIGH"), help="with --plant sim: difficulty range (default: 0 1)")
    g.add_argument("--seed", type=int, default=0, help="with --plant sim: course seed, as in `flipper eval` (default: 0)")
    g.add_argument("--record", type=Path, metavar="JSON", help="with --plant sim: write the robot's poses every 0.1 s here (to render a video)")
    v.set_defaults(func=virtual_robot_main)


# -- implementations ------------------------------------------------------------------
def _logging(verbose: int) -> None:
    level = logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if verbose < 2:
        logging.getLogger("canopen").setLevel(logging.WARNING)


def _config(args: argparse.Namespace):
    from ..hardware.config import HardwareConfig

    base = HardwareConfig()
    if args.config is not None:
        base = HardwareConfig.from_dict(json.loads(args.config.read_text()))
    return base.with_bus(interface=args.interface, channel=args.channel, bitrate=args.bitrate).validate()


def load_policy_arg(spec: str) -> Any:
    """The policy ``--policy`` names (policies.runtime.registry: a name or an exported policy's path)."""
    from ..policies.runtime.registry import resolve

    return resolve(spec)


def _stop_on_signals(stop: threading.Event) -> Callable[[], None]:
    """SIGINT/SIGTERM set ``stop``; returns a function that puts the old handlers back."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum: int, frame: Any) -> None:
        stop.set()

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for sig, h in old.items():
            signal.signal(sig, h)

    return restore


def deploy_main(args: argparse.Namespace) -> int:
    from ..hardware.deploy import deploy
    from ..hardware.errors import HardwareError
    from ..hardware.mcap_telemetry import can_log_for
    from ..hardware.timing import set_realtime_priority

    _logging(args.verbose)
    operator = None
    try:
        config = _config(args)
        if args.routine:
            from ..policies.runtime.routines import RoutineOperator, RoutinePolicy, duration as routine_duration, routine

            steps = routine(args.routine)
            policy, operator = RoutinePolicy(steps), RoutineOperator(steps)
            if args.duration is None:
                args.duration = routine_duration(steps) + 2.0
        else:
            policy = load_policy_arg(args.policy)
    except (HardwareError, ValueError, OSError) as exc:
        print(f"flipper deploy: {exc}", file=sys.stderr)
        return 2
    virtual = args.virtual_robot if args.virtual_robot is not None else config.bus.interface == "virtual"
    duration = args.duration if args.duration is not None else (10.0 if virtual and config.bus.interface == "virtual" else None)
    stop = threading.Event()
    restore = _stop_on_signals(stop)
    remote = config.bus.interface == "remote" and not virtual
    perception = None
    if remote:  # a virtual robot in another process: its heightmap and its end of run come over the connection
        from ..hardware.remote import RemotePerception, link, robot_status, watch_link

        perception = RemotePerception(config.bus.channel)
        watch_link(config.bus.channel, stop, silent_after=args.link_timeout)
        episode = (robot_status(config.bus.channel) or {}).get("episode")
        if episode and not args.speed:  # a simulated course: the operator speed of its episode, as in-process
            args.speed = float(episode.get("speed_command", 0.0))
    if args.rt_priority:
        set_realtime_priority(args.rt_priority)
    plant = None
    speed = args.speed
    if args.plant == "sim":
        if not virtual:
            print("flipper deploy: --plant sim needs the in-process virtual robot", file=sys.stderr)
            return 2
        from ..integration.sim_plant import SimPerception, SimPlant  # the simulator only when asked for

        plant_config = None
        if args.plant_file:
            from ..sim.config import load_plant

            try:
                plant_config = load_plant(args.plant_file)
            except (OSError, ValueError) as exc:
                print(f"flipper deploy: --plant-file {args.plant_file}: {exc}", file=sys.stderr)
                return 2
        terrain = args.terrain or ("flat" if args.routine else "mixed")  # a routine runs on flat ground
        plant = SimPlant(terrain, tuple(args.difficulty), args.seed, config=plant_config)
        perception = SimPerception(plant)
        speed = speed or plant.info["speed_command"]
        duration = args.duration if args.duration is not None else 90.0
        if not args.routine:  # a routine stands still on purpose: it is no stuck episode
            _watch_episode(plant, stop)
    try:
        with can_log_for(args.telemetry, args.log) as can_log:  # an MCAP file takes its frames from the CAN log
            report = deploy(config, policy, duration=duration, speed=speed, operator=operator, can_log=can_log, telemetry=args.telemetry,
                            virtual_robot=virtual, robot_mode=args.robot_mode, stop=stop, plant=plant, perception=perception)
        report["can_log"] = str(args.log) if args.log else None
    except HardwareError as exc:
        print(f"flipper deploy: {exc}", file=sys.stderr)
        return 2
    finally:
        restore()
    if remote:
        lk = link(config.bus.channel)
        if lk.reason:
            print(f"flipper deploy: {lk.reason}", file=sys.stderr)
        ep = lk.events.get("status")
        if ep and ep.get("started"):
            report["episode"] = ep
            print(f"course {ep.get('terrain')}: {ep.get('outcome')} after {ep.get('time', 0.0):.1f} s, x = {ep.get('x', 0.0):.2f} of {ep.get('goal_x', 0.0):.2f} m")
        report["link"] = {"reason": lk.reason, "lost": lk.lost.is_set()}
    if plant is not None:
        st = plant.status()
        report["episode"] = {k: st[k] for k in ("terrain", "difficulty", "x", "goal_x", "goal_reached", "tipped", "stuck", "time")}
        print(f"course {st['terrain']} (difficulty {st['difficulty']:.2f}): "
              + ("reached the goal" if st["goal_reached"] else "tipped over" if st["tipped"] else "stuck" if st["stuck"] else "did not finish")
              + f" after {st['time']:.1f} s, x = {st['x']:.2f} of {st['goal_x']:.2f} m")
    text = json.dumps(report, indent=2, default=str)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    t, b = report["timing"], report["bus"]
    print(f"cycles {t['cycles']}  jitter p50/p99 {t['jitter_p50_ms']:.3f}/{t['jitter_p99_ms']:.3f} ms  overruns {t['overruns']}  "
          f"TPDO->RPDO p99 {t['latency_p99_ms']:.3f} ms  bus load {100 * b['load_nominal']:.1f}% "
          f"({100 * b['load_worst_case']:.1f}% worst-case stuffing)  safety {report['final_safety_state']}")
    for e in report["safety"]["events"]:
        print(f"  safety {e['from']} -> {e['to']}{' [' + e['node'] + ']' if e['node'] else ''}: {e['reason']}")
    if remote and report["link"]["lost"] and not report.get("episode", {}).get("done"):
        return 3
    return 0 if report["ok"] else 1


def _watch_episode(plant: Any, stop: threading.Event) -> None:
    """Ends the run when the simulated episode is over (goal, tip-over, stuck)."""

    def watch() -> None:
        while not stop.is_set():
            if getattr(plant, "episode_start", None) is not None and plant.time > 1.0 and plant.status()["done"]:
                stop.set()
            time.sleep(0.05)

    threading.Thread(target=watch, name="episode watch", daemon=True).start()


def virtual_robot_main(args: argparse.Namespace) -> int:
    from ..hardware.errors import HardwareError
    from ..hardware.virtual import VirtualRobot

    _logging(max(args.verbose, 1))
    try:
        config = _config(args)
    except (HardwareError, ValueError, OSError) as exc:
        print(f"flipper virtual-robot: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    restore = _stop_on_signals(stop)
    if not args.serve:
        if config.bus.interface == "virtual":
            print("note: the virtual interface is in-process only; no other process can reach this robot", file=sys.stderr)
        with contextlib.ExitStack() as stack:
            stack.callback(restore)
            robot = stack.enter_context(VirtualRobot(config.bus.interface, config.bus.channel, mode=args.mode, config=config))
            print(f"virtual robot on {config.bus.interface}/{config.bus.channel}: drives "
                  + ", ".join(f"{n}={d.node_id}" for n, d in robot.drives.items()) + f", imu={robot.imu.node_id}; Ctrl-C stops")
            end = time.monotonic() + args.duration if args.duration is not None else None
            while not stop.is_set() and (end is None or time.monotonic() < end):
                stop.wait(0.1)
            print(f"stopping after {robot.sync_count} SYNCs")
        return 0
    from ..hardware.timing import set_realtime_priority
    from ..hardware.virtual.process import serve, write_status

    if args.rt_priority:
        set_realtime_priority(args.rt_priority)

    kw: dict[str, Any] = {}
    recorder = None
    if args.plant == "sim":
        from ..integration.sim_plant import PoseRecorder, SimPerception, SimPlant, status_with_pose  # the simulator only when asked for

        plant = SimPlant(args.terrain, tuple(args.difficulty), args.seed)
        kw = {"plant": plant, "perception": SimPerception(plant), "heightmap_period": 1.0 / plant.env.config.sensors.heightmap_hz,
              "episode": lambda: status_with_pose(plant), "begin_episode": plant.begin_episode}
        if args.record is not None:
            recorder = PoseRecorder(plant, every=0.1)
            kw["on_tick"] = lambda vr: recorder.tick()
    try:
        final = serve(config, port=args.port, mode=args.mode, stop=stop, duration=args.duration, port_file=args.port_file,
                      announce=lambda line: print(line, flush=True), **kw)
    except OSError as exc:
        print(f"flipper virtual-robot: cannot serve on 127.0.0.1:{args.port}: {exc}", file=sys.stderr)
        return 2
    finally:
        restore()
    if recorder is not None:
        recorder.write(args.record)
    if args.status_file is not None:
        write_status(args.status_file, final)
    ep = final.get("episode")
    print("virtual robot stopped after %d SYNCs%s" % (final["sync_count"], f"; episode: {ep['outcome']}" if ep else ""), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="flipper", description="flipperctl hardware commands")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
