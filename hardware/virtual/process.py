"""The virtual robot as a process of its own: its drives and IMU on a python-can ``virtual``
channel, served to other processes over loopback by :class:`~flipperctl.hardware.remote.RobotServer`
(what ``flipper virtual-robot`` runs).

A controller connects with ``interface = "remote"``, ``channel = <url>``.  Besides the
bus the robot publishes, over the same connection (hardware.remote's robot events):

* ``heightmap``: the perception source's latest map, at its own rate (a real robot's
  mapping pipeline);
* ``alive``: every 0.2 s, so that silence means a frozen or dead robot process;
* ``status``: the plant's episode status (``episode()``, e.g. SimPlant.status) at 20 Hz.
  The episode clock starts when every drive has been enabled.  When the episode is over
  (goal, tip-over, stuck) the status says ``done`` with the outcome; the controller stops
  its run on it; the robot waits for the controller to disconnect (``linger`` s at most)
  and ends.  The same status, with each drive's state and faults, is served as JSON at
  ``GET /status`` on the same port.

A controller that disconnects or dies loses its heartbeat on the bus at once (the
server stops it), so the drives stop within their consumer timeout; the robot keeps
serving and a new controller may connect.  SIGUSR1 cuts every connection (a bridge
that fails, for the crash-fault scenarios).
"""

from __future__ import annotations

import gc
import json
import logging
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import protocol as p
from ..config import HardwareConfig
from ..perception import PerceptionSource
from ..remote import RobotServer
from .plant import Plant
from .robot import VirtualRobot

logger = logging.getLogger(__name__)

STATUS_PERIOD = 0.05  # s between status events
ALIVE_PERIOD = 0.2  # s between alive events
OUTCOMES = ("goal_reached", "tipped", "stuck")


def _outcome(st: dict) -> str:
    return next((k for k in OUTCOMES if st.get(k)), "running")


def drive_states(vr: VirtualRobot) -> dict[str, Any]:
    """Each drive's CiA 402 state, its last state changes (wall-clock time) and its faults."""
    offset = time.time() - time.monotonic()
    return {name: {"state": d.state, "changes": [(t + offset, s) for t, s in d.state_times[-6:]],
                   "faults": [(code, why, t + offset) for code, why, t in d.faults[-4:]]}
            for name, d in vr.drives.items()}


def serve(
    config: HardwareConfig,
    plant: Plant | None = None,
    *,
    port: int = 0,
    mode: str = "realtime",
    perception: PerceptionSource | None = None,
    heightmap_period: float = 0.1,
    episode: Callable[[], dict] | None = None,
    begin_episode: Callable[[], None] | None = None,
    on_tick: Callable[[VirtualRobot], None] | None = None,
    stop: threading.Event | None = None,
    duration: float | None = None,
    port_file: str | Path | None = None,
    linger: float = 5.0,
    announce: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Serve the virtual robot until ``stop``, ``duration`` or the end of the episode; returns
    the final status (episode, drives, connections with their frame counts)."""
    stop = stop or threading.Event()
    channel = f"robot_{os.getpid()}_{int(time.time() * 1000) % 100000}"
    vr = VirtualRobot("virtual", channel, plant, mode=mode, config=config)
    started: dict[str, Any] = {"episode": None}
    lock = vr.lock

    def status() -> dict[str, Any]:
        with lock:
            st: dict[str, Any] = {"pid": os.getpid(), "sync_count": vr.sync_count, "drives": drive_states(vr)}
            if episode is not None:
                ep = dict(episode())
                ep["outcome"] = _outcome(ep)
                ep["started"] = started["episode"] is not None
                st["episode"] = ep
        return st

    with vr, RobotServer(channel, port, bitrate=config.bus.bitrate, status=status) as server:
        if threading.current_thread() is threading.main_thread():
            # SIGUSR1 cuts every bridge connection: a bridge that fails, for fault tests.
            signal.signal(signal.SIGUSR1, lambda signum, frame: logger.warning("SIGUSR1: dropped %d connections", server.drop_clients()))
        if config.timing.freeze_gc:
            gc.freeze()  # as the controller does (timing.freeze_gc): a full collection of this heap stalls the drives for 100 ms and more
        if port_file is not None:
            tmp = Path(str(port_file) + ".tmp")
            tmp.write_text(server.url + "\n")
            tmp.replace(port_file)  # readers never see half a URL
        announce(f"virtual robot serving {server.url} (loopback only): drives "
                 + ", ".join(f"{n}={d.node_id}" for n, d in vr.drives.items()) + f", imu={vr.imu.node_id}")
        end = None if duration is None else time.monotonic() + duration
        next_map = next_status = next_alive = 0.0
        done_at: float | None = None
        while not stop.is_set() and (end is None or time.monotonic() < end):
            now = time.monotonic()
            if started["episode"] is None and all(d.state == p.OPERATION_ENABLED for d in vr.drives.values()):
                started["episode"] = now
                if begin_episode is not None:
                    with lock:
                        begin_episode()
            if perception is not None and now >= next_map and server.clients:
                next_map = now + heightmap_period
                with lock:
                    hm = perception.heightmap()
                if hm is not None:
                    # JSON has no NaN: a missing cell travels as null
                    server.publish("heightmap", {"shape": list(hm.shape), "cells": [None if v != v else round(float(v), 4) for v in hm.ravel()]})
            if now >= next_alive and server.clients:
                # The bridge is alive even while the bus is quiet (nodes pre-operational, heartbeats
                # off): a controller that hears nothing for a while knows this process is frozen.
                next_alive = now + ALIVE_PERIOD
                server.publish("alive", {"sync_count": vr.sync_count})
            if on_tick is not None:
                with lock:
                    on_tick(vr)
            if episode is not None and now >= next_status:
                next_status = now + STATUS_PERIOD
                with lock:
                    ep = dict(episode()) if started["episode"] is not None else {"done": False}
                ep["outcome"] = _outcome(ep)
                ep["started"] = started["episode"] is not None
                ep["done"] = bool(ep.get("done")) and ep["started"]
                if server.clients:
                    server.publish("status", {k: v for k, v in ep.items() if isinstance(v, (bool, int, float, str, list))}
                                   | {"flipper_position": [float(v) for v in np.asarray(ep.get("flipper_position", []))]})
                if ep["done"] and done_at is None:
                    done_at = now
                    logger.warning("episode over: %s; waiting for the controller to disconnect", ep["outcome"])
            if done_at is not None and (not server.clients or time.monotonic() - done_at > linger):
                break
            time.sleep(0.01)
        final = server.status() | status()
    return final


def write_status(path: str | Path, status: dict[str, Any]) -> None:
    Path(path).write_text(json.dumps(status, indent=1, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)) + "\n")
