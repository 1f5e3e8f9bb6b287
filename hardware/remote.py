"""The CAN bus between processes over loopback: python-can-remote's websocket bridge.

On the robot the controller runs alone on its computer and reaches the drives over
``socketcan``.  In the demo and the tests the virtual robot is another process: it
holds a python-can ``virtual`` channel with its drives and IMU on it, and a
:class:`RobotServer` serves that channel over a websocket bound to 127.0.0.1 (never
another address).  The controller connects by configuration alone::

    [bus]
    interface = "remote"
    channel = "ws://127.0.0.1:54701/"

``open_bus`` then opens a :class:`LoopbackRemoteBus`, python-can-remote's client with
what the controller relies on from a CAN interface:

* errors are ``can.CanError`` (a closed connection is a failed send, not a traceback);
* ``receive_own_messages`` echoes our frames locally with ``is_rx=False`` (the bridge's
  wire format carries no direction, so a server-side echo would read as another node's);
* frames sent and received over the connection are counted, so that both ends can be
  compared (a frame lost on the way shows as a difference);
* ``shutdown`` is bounded even when the server is frozen.

The controller's heartbeat goes out as python-can-remote's periodic task, which the
server runs on its side (as socketcan's BCM runs it in the kernel): when the connection
closes (the controller killed, the bridge dropped) the server stops it at once, so the
drives' heartbeat consumers see it go and stop the robot within their timeout.

Besides CAN frames the server sends *robot events* over the same connection, for what
a real robot gets from outside its CAN bus: ``heightmap`` (its mapping pipeline's
output, for :class:`RemotePerception`) and ``status`` (an evaluation run's end: goal,
tip-over, stuck).  A process's connections to one server share one :class:`RobotLink`
(``link(url)``), which records those events and whether the connection was lost.
"""

from __future__ import annotations

import json
import logging
import os
import select
import socket
import threading
import time
from collections import deque
from typing import Any, Callable
from urllib.parse import urlparse

import can
import numpy as np

from .perception import PerceptionSource

logger = logging.getLogger(__name__)

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
LISTEN_HOST = "127.0.0.1"
EVENT_PREFIX = "robot_"


def loopback_url(channel: str) -> str:
    """``channel`` as a ws:// URL, checked to point at this host only (the bridge carries no
    authentication: it must never reach or be reached from the network)."""
    url = channel if "://" in channel else "ws://" + channel
    parsed = urlparse(url)
    if parsed.scheme != "ws":
        raise can.CanInitializationError(f"remote channel {channel!r}: scheme must be ws:// (loopback only)")
    if parsed.hostname not in LOOPBACK_HOSTS:
        raise can.CanInitializationError(f"remote channel {channel!r}: host must be one of {', '.join(LOOPBACK_HOSTS)} (loopback only)")
    if parsed.port is None:
        raise can.CanInitializationError(f"remote channel {channel!r}: give the port, e.g. ws://127.0.0.1:54701/")
    return f"ws://{parsed.hostname}:{parsed.port}{parsed.path or '/'}"


class RobotLink:
    """What one process knows about one robot server beyond its CAN frames."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.events: dict[str, Any] = {}  # kind -> latest payload
        self.ended = threading.Event()  # the robot's run is over (status done) or the connection is gone
        self.lost = threading.Event()  # a connection closed unexpectedly
        self.reason = ""
        self.last_rx = time.monotonic()
        self.connected = False  # a bus has connected (silence counts from then on)
        self._listeners: list[Callable[[str, Any], None]] = []

    def on_event(self, fn: Callable[[str, Any], None]) -> None:
        self._listeners.append(fn)

    def event(self, kind: str, payload: Any) -> None:
        self.events[kind] = payload
        if kind == "status" and isinstance(payload, dict) and payload.get("done"):
            self.reason = self.reason or f"the virtual robot's run ended: {payload.get('outcome', 'done')}"
            self.ended.set()
        for fn in self._listeners:
            fn(kind, payload)

    def connection_lost(self, why: str) -> None:
        if not self.ended.is_set():
            self.reason = f"connection to the virtual robot at {self.url} lost: {why}"
            logger.error("%s", self.reason)
        self.lost.set()
        self.ended.set()

    def silent_for(self) -> float:
        return time.monotonic() - self.last_rx


_links: dict[str, RobotLink] = {}
_links_lock = threading.Lock()


def link(channel: str, *, reconnect: bool = False) -> RobotLink:
    """The process-wide :class:`RobotLink` of the server at ``channel`` (``reconnect``: a fresh
    one if the last was lost: a new connection starts a new link)."""
    url = loopback_url(channel)
    with _links_lock:
        if url not in _links or (reconnect and _links[url].lost.is_set()):
            _links[url] = RobotLink(url)
        return _links[url]


class LoopbackRemoteBus(can.BusABC):
    """python-can-remote's client, loopback only; see the module docstring."""

    SHUTDOWN_WAIT = 0.5  # s for the server's close handshake

    def __init__(self, channel: str, receive_own_messages: bool = False, **config: Any) -> None:
        from can_remote.client import RemoteClientProtocol
        from can_remote.websocket import WebSocket

        self.url = loopback_url(channel)
        self.link = link(self.url, reconnect=True)
        config.pop("ssl_context", None)
        try:
            ws = WebSocket(self.url, ["can.binary+json.v1", "can.json.v1"])
            self.remote_protocol = RemoteClientProtocol({k: v for k, v in config.items() if k in ("bitrate",)}, ws)
        except (OSError, AssertionError, can.CanError) as exc:
            raise can.CanInitializationError(f"cannot connect to {self.url}: {exc}") from exc
        self._ws = ws
        self.link.connected = True
        self.link.last_rx = time.monotonic()
        self.socket = ws.socket
        self.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.channel = channel
        self.channel_info = self.remote_protocol.channel_info
        self.receive_own_messages = receive_own_messages
        self._echo: deque[can.Message] = deque()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.tx_frames = 0  # frames written to the connection
        self.rx_frames = 0  # frames read from it (including those drained at shutdown)
        self._closed_reason = ""
        super().__init__(channel)

    # -- python-can interface -----------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        from can_remote.websocket import WebsocketClosed

        if self._closed_reason:
            raise can.CanOperationError(f"{self.url}: {self._closed_reason}")
        try:
            self.remote_protocol.send_msg(msg)
        except (OSError, WebsocketClosed) as exc:
            self._lost(f"send failed: {exc}")
            raise can.CanOperationError(f"{self.url}: {self._closed_reason}") from exc
        self.tx_frames += 1
        if self.receive_own_messages:
            echo = can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                               is_remote_frame=msg.is_remote_frame, dlc=msg.dlc, data=msg.data, is_rx=False, channel=self.channel)
            self._echo.append(echo)
            try:
                os.write(self._wake_w, b"\0")
            except BlockingIOError:
                pass  # the reader is awake anyway

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        from can_remote.protocol import RemoteError
        from can_remote.websocket import WebsocketClosed

        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._echo:
                try:
                    os.read(self._wake_r, 1)
                except BlockingIOError:
                    pass
                return self._echo.popleft(), False
            if self._closed_reason:
                raise can.CanOperationError(f"{self.url}: {self._closed_reason}")
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self.socket, self._wake_r], [], [], left)
            if not ready:
                return None, False
            if self.socket not in ready:
                continue
            try:
                event = self.remote_protocol.recv(0)
            except WebsocketClosed as exc:
                self._lost(f"closed by the server ({exc})")
                raise can.CanOperationError(f"{self.url}: {self._closed_reason}") from exc
            except RemoteError as exc:
                raise can.CanOperationError(f"{self.url}: the server reports {exc}") from exc
            except OSError as exc:
                self._lost(f"receive failed: {exc}")
                raise can.CanOperationError(f"{self.url}: {self._closed_reason}") from exc
            self.link.last_rx = time.monotonic()
            if isinstance(event, can.Message):
                self.rx_frames += 1
                event.channel = self.channel
                return event, False
            if isinstance(event, dict) and str(event.get("type", "")).startswith(EVENT_PREFIX):
                self.link.event(event["type"][len(EVENT_PREFIX):], event.get("payload"))
            if deadline is not None and time.monotonic() >= deadline:
                return None, False

    def _send_periodic_internal(self, msgs: Any, period: float, duration: float | None = None, autostart: bool = True,
                                modifier_callback: Any = None) -> can.broadcastmanager.CyclicSendTaskABC:
        """Runs on the server's side (see the module docstring)."""
        task = _ServerCyclicTask(self, msgs, period, duration)
        if autostart:
            task.start()
        return task

    def fileno(self) -> int:
        return self.socket.fileno()

    def shutdown(self) -> None:
        """Close handshake, bounded: the frames still in flight are read (and counted)."""
        if self._is_shutdown:
            return
        from can_remote.websocket import WebsocketClosed

        if not self._closed_reason:
            self._closed_reason = "shut down"
            try:
                self._ws.close()
                end = time.monotonic() + self.SHUTDOWN_WAIT
                while time.monotonic() < end and self._ws.wait(max(0.0, end - time.monotonic())):
                    event = self.remote_protocol.recv(0)
                    if isinstance(event, can.Message):
                        self.rx_frames += 1
            except (WebsocketClosed, OSError, can.CanError):
                pass
        try:
            self.socket.close()
        except OSError:
            pass
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        super().shutdown()

    def _lost(self, why: str) -> None:
        if not self._closed_reason:
            self._closed_reason = why
            self.link.connection_lost(why)


class _ServerCyclicTask(can.broadcastmanager.LimitedDurationCyclicSendTaskABC):
    """A periodic frame the server sends (python-can-remote's periodic_start / periodic_stop)."""

    def __init__(self, bus: LoopbackRemoteBus, messages: Any, period: float, duration: float | None) -> None:
        self.bus = bus
        super().__init__(messages, period, duration)

    def _each(self, send: Callable[[can.Message], None]) -> None:
        from can_remote.websocket import WebsocketClosed

        try:
            for msg in self.messages:
                send(msg)
        except (OSError, WebsocketClosed) as exc:
            logger.warning("periodic frame on %s: %s", self.bus.url, exc)

    def start(self) -> None:
        self._each(lambda m: self.bus.remote_protocol.send_periodic_start(m, self.period, self.duration))

    def stop(self) -> None:
        self._each(lambda m: self.bus.remote_protocol.send_periodic_stop(m.arbitration_id))


# -- the server ----------------------------------------------------------------------------


def _server_classes() -> tuple[type, type]:
    """The handler and protocol classes (can_remote imported only when serving)."""
    from can_remote.server import ClientRequestHandler, RemoteServerProtocol
    from can_remote.websocket import WebSocket, WebsocketClosed, get_accept_key

    class Protocol(RemoteServerProtocol):
        """One controller's connection: counts frames both ways, and stops the controller's
        periodic tasks (its heartbeat) the moment the connection ends."""

        def __init__(self, server: "RobotServer", config: dict, websocket: WebSocket, peer: str) -> None:
            websocket._send_lock = threading.RLock()
            close = websocket.close

            def close_locked(*args: Any, **kwargs: Any) -> None:  # no frame may follow the close frame
                with websocket._send_lock:
                    close(*args, **kwargs)

            websocket.close = close_locked
            self.server, self.peer = server, peer
            self.rx_frames = 0  # frames read from the controller and put on the bus
            self.tx_frames = 0  # frames from the bus written to the controller
            self.opened = time.time()
            self.closed_at: float | None = None
            self.close_reason = ""
            super().__init__(config, websocket)

        def run(self) -> None:
            self._send_thread.start()
            try:
                self._receive_from_client()
            except Exception as exc:  # noqa: BLE001 - any failure ends this connection only
                self.close_reason = self.close_reason or f"{type(exc).__name__}: {exc}"
                try:
                    self.terminate(exc)
                except OSError:
                    pass
            finally:
                # The heartbeat first: drives must see the controller go as soon as it has gone.
                self.bus.stop_all_periodic_tasks()
                self.running = False
                self.closed_at = time.time()
                if self._send_thread.is_alive():
                    self._send_thread.join(1.0)
                self.bus.shutdown()
                logger.warning("controller %s disconnected (%s): its heartbeat stopped; frames rx %d tx %d",
                               self.peer, self.close_reason or "closed", self.rx_frames, self.tx_frames)

        def _receive_from_client(self) -> None:
            while self.running:
                try:
                    event = self.recv()
                except WebsocketClosed as exc:
                    self.close_reason = self.close_reason or f"websocket closed ({exc})"
                    break
                except OSError as exc:
                    self.close_reason = self.close_reason or f"connection error ({exc})"
                    break
                if event is None:
                    continue
                if isinstance(event, can.Message):
                    self.bus.send(event, timeout=0.01)
                    self.rx_frames += 1
                elif event["type"] == "periodic_start":
                    msg = can.Message(**event["payload"]["msg"])
                    task = self._send_tasks.pop(msg.arbitration_id, None)
                    if task is not None:
                        task.stop()
                    self._send_tasks[msg.arbitration_id] = self.bus.send_periodic(msg, event["payload"]["period"], event["payload"].get("duration"))
                elif event["type"] == "periodic_stop":
                    task = self._send_tasks.pop(event["payload"], None)
                    if task is not None:
                        task.stop()

        def _send_to_client(self) -> None:
            ws = self._ws
            while self.running:
                try:
                    msg = self.bus.recv(0.1)
                except can.CanError as exc:
                    logger.error("server bus: %s", exc)
                    continue
                if msg is None:
                    continue
                try:
                    with ws._send_lock:
                        if ws.closed:
                            break
                        self.send_msg(msg)
                        self.tx_frames += 1
                except OSError as exc:
                    self.close_reason = self.close_reason or f"send to the controller failed ({exc})"
                    self.drop()
                    break

        def send_event(self, kind: str, payload: Any) -> None:
            try:
                self.send(EVENT_PREFIX + kind, payload)
            except OSError:
                pass

        def drop(self) -> None:
            """Cut the connection without a close handshake (a bridge that goes away)."""
            self.close_reason = self.close_reason or "dropped by the server"
            try:
                self._ws.socket.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

        def as_dict(self) -> dict[str, Any]:
            return {"peer": self.peer, "rx_frames": self.rx_frames, "tx_frames": self.tx_frames, "opened": self.opened,
                    "closed": self.closed_at, "reason": self.close_reason}

    class Handler(ClientRequestHandler):
        """The websocket bridge, plus GET /status (the robot's state as JSON); nothing else."""

        def do_GET(self) -> None:
            if self.headers.get("Upgrade", "").lower() == "websocket":
                self._websocket()
            elif self.path.split("?")[0] == "/status":
                body = json.dumps(self.server.status(), default=_jsonable).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)
            else:
                self.send_error(404)

        def _websocket(self) -> None:
            self.send_response(101)
            self.send_header("Upgrade", "WebSocket")
            self.send_header("Connection", "Upgrade")
            self.send_header("Sec-WebSocket-Accept", get_accept_key(self.headers["Sec-WebSocket-Key"]))
            offered = [s.strip() for s in self.headers.get("Sec-WebSocket-Protocol", "can.json.v1").split(",")]
            proto = "can.binary+json.v1" if "can.binary+json.v1" in offered else "can.json.v1"
            self.send_header("Sec-WebSocket-Protocol", proto)
            self.end_headers()
            self.request.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            ws = WebSocket(None, proto, sock=self.request)
            peer = f"{self.client_address[0]}:{self.client_address[1]}"
            conn = Protocol(self.server, self.server.config, ws, peer)
            logger.info("controller %s connected", peer)
            with self.server.lock:
                self.server.clients.append(conn)
                self.server.history.append(conn)
            try:
                conn.run()
            finally:
                with self.server.lock:
                    self.server.clients.remove(conn)
            self.close_connection = True

    return Handler, Protocol


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    return str(v)


class RobotServer:
    """Serves the python-can ``virtual`` channel ``channel`` of this process over a websocket
    on 127.0.0.1:``port`` (0: a free port; see ``url``)."""

    def __init__(self, channel: str, port: int = 0, *, host: str = LISTEN_HOST, status: Callable[[], dict] | None = None,
                 bitrate: int | None = None) -> None:
        from can_remote.server import RemoteServer

        if host not in ("127.0.0.1", "::1"):
            raise ValueError(f"the CAN bridge listens on loopback only (127.0.0.1), got host {host!r}")
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be in [0, 65535], got {port}")
        handler, _ = _server_classes()
        config: dict[str, Any] = {"interface": "virtual", "channel": channel, "receive_own_messages": False}
        if bitrate is not None:
            config["bitrate"] = bitrate

        class Server(RemoteServer):
            def __init__(inner) -> None:  # noqa: N805 - a closure over this server's settings
                inner.lock = threading.Lock()
                inner.history = []
                inner.status = self.status
                RemoteServer.__init__(inner, host, port, **config)
                inner.RequestHandlerClass = handler

        self._server = Server()
        self._status = status or (lambda: {})
        self.channel = channel
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self._server.server_port)

    @property
    def address(self) -> tuple[str, int]:
        return self._server.server_address[:2]

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/"

    @property
    def clients(self) -> list:
        with self._server.lock:
            return list(self._server.clients)

    @property
    def connections(self) -> list:
        """Every connection so far, open or closed, oldest first."""
        with self._server.lock:
            return list(self._server.history)

    def status(self) -> dict[str, Any]:
        st = dict(self._status())
        st["connections"] = [c.as_dict() for c in self.connections]
        return st

    def publish(self, kind: str, payload: Any) -> None:
        """A robot event to every connected controller (see the module docstring)."""
        for c in self.clients:
            c.send_event(kind, payload)

    def drop_clients(self) -> int:
        """Cut every connection (the bridge failing); returns how many."""
        cs = self.clients
        for c in cs:
            c.drop()
        return len(cs)

    def start(self) -> "RobotServer":
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.1}, name=f"can bridge :{self.port}", daemon=True)
        self._thread.start()
        logger.info("CAN bridge for virtual/%s on %s", self.channel, self.url)
        return self

    def stop(self) -> None:
        if self._thread is not None:
            self._server.shutdown()
            self._thread.join(2.0)
            self._thread = None
        self.drop_clients()
        deadline = time.monotonic() + 2.0
        while self.clients and time.monotonic() < deadline:
            time.sleep(0.01)
        self._server.server_close()

    def __enter__(self) -> "RobotServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def robot_status(channel: str, timeout: float = 2.0) -> dict[str, Any] | None:
    """The robot server's ``GET /status`` (drives, episode, connections), or None if it does not answer."""
    import urllib.request

    url = loopback_url(channel).replace("ws://", "http://", 1).rstrip("/") + "/status"
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:  # noqa: S310 - loopback only (loopback_url)
            return json.loads(r.read())
    except (OSError, ValueError):
        return None


class RemotePerception(PerceptionSource):
    """The heightmap the virtual robot publishes (its ``heightmap`` events)."""

    def __init__(self, channel: str, shape: tuple[int, int] | None = None) -> None:
        self.channel = channel
        self.shape = shape
        self._map: np.ndarray | None = None
        self._seen: Any = None

    def heightmap(self) -> np.ndarray | None:
        payload = link(self.channel).events.get("heightmap")
        if payload is not None and payload is not self._seen:
            self._seen = payload
            arr = np.array([np.nan if c is None else c for c in payload["cells"]], dtype=np.float32).reshape(payload["shape"])
            self._map = arr
        return self._map


def watch_link(channel: str, stop: threading.Event, silent_after: float = 1.0, period: float = 0.05) -> threading.Thread:
    """Sets ``stop`` when the robot at ``channel`` ends its run, its connection is lost, or it has
    been silent for ``silent_after`` s (a frozen process); ``link(channel).reason`` says which."""
    lk = link(channel)

    def watch() -> None:
        while not stop.is_set():
            if lk.ended.is_set():
                stop.set()
                return
            if lk.connected and lk.silent_for() > silent_after:
                lk.reason = f"the virtual robot at {lk.url} has sent nothing for {lk.silent_for():.1f} s (frozen?)"
                logger.error("%s", lk.reason)
                lk.ended.set()
                stop.set()
                return
            time.sleep(period)

    t = threading.Thread(target=watch, name="robot link watch", daemon=True)
    t.start()
    return t
