"""Ray, for spreading evaluation episodes and tuning trials over a cluster (the ``[scale]`` extra).

Ray is imported here only, and only when a command is given ``--ray ADDRESS``:

- ``local`` starts a Ray instance on this machine that stays on loopback: usage statistics off,
  no dashboard, node address 127.0.0.1, and Ray's single-machine mode
  (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``), without which Ray replaces a loopback node address
  by the machine's network address and its servers listen on every interface.
  :func:`listening_sockets` lists what the instance listens on.
- ``ray://HOST:10001`` (Ray Client) or ``HOST:6379`` (the head's GCS) joins a running cluster
  (``ray start --head`` on a machine); then the network traffic to it is what was asked for.

What a task ships to its worker is plain data and functions of this package by reference: every
node needs this package installed at the same version (docs/scale_out.md).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

LOCAL = "local"

class RayError(ValueError):
    """Ray cannot be used as asked (not installed, imported too early, a bad address or CPU count)."""


# The cluster this process spreads evaluation episodes over (evaluation.run_episodes), set by
# episodes_on() in the process that drives the run, never in a Ray worker.
_episode_cluster: Any = None


def import_ray(local: bool) -> Any:
    """The ray module, imported with usage statistics off (and, for a local instance, on loopback only)."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    if local:
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # read when ray is imported: keeps the node on 127.0.0.1
    already = "ray" in sys.modules
    try:
        import ray
    except ImportError:
        raise RayError("--ray needs Ray: pip install 'flipperctl[scale]' (or .[scale] in a checkout)") from None
    if local and already:
        from ray._private import ray_constants

        if ray_constants.ENABLE_RAY_CLUSTER:
            raise RayError("ray was imported before a local instance could be kept on loopback; start it through "
                               "policies.learning.ray_cluster before anything imports ray")
    return ray


def on_loopback(address: str) -> bool:
    """Whether a cluster address (HOST:PORT or ray://HOST:PORT) names this machine's loopback."""
    import ipaddress

    host = address.split("://", 1)[-1].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@contextlib.contextmanager
def connect(address: str, num_cpus: int | None = None) -> Iterator[Any]:
    """Ray, started (``local``, with ``num_cpus``, default all cores) or joined (a cluster address),
    and shut down on leaving; a Ray this process already runs is used as it is and left running."""
    if not address:
        raise RayError("--ray needs an address: local, ray://HOST:10001 or HOST:6379")
    local = address == LOCAL
    if num_cpus is not None and not local:
        raise RayError(f"a cluster sets its own CPUs: num_cpus goes with --ray local only, got --ray {address}")
    if num_cpus is not None and num_cpus < 1:
        raise RayError(f"num_cpus must be >= 1, got {num_cpus}")
    ray = import_ray(local or on_loopback(address))  # a cluster on this machine: the driver stays on loopback too
    if ray.is_initialized():
        yield ray
        return
    if local:
        # address="local": a new instance even where RAY_ADDRESS names a cluster.
        # worker_niceness 0: Ray's default of 15 would run the episodes behind everything else on a shared machine,
        # where a local worker process (--workers) runs at the caller's priority.
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False, _node_ip_address="127.0.0.1",
                 log_to_driver=False, logging_level="warning", configure_logging=True, _system_config={"worker_niceness": 0})
    else:
        ray.init(address=address, log_to_driver=False, logging_level="warning")
    try:
        yield ray
    finally:
        ray.shutdown()


@contextlib.contextmanager
def episodes_on(address: str, num_cpus: int | None = None) -> Iterator[Any]:
    """Inside: evaluation.run_episodes runs its chunks of episodes as Ray tasks on ``address``."""
    global _episode_cluster
    with connect(address, num_cpus) as ray:
        previous, _episode_cluster = _episode_cluster, ray
        try:
            yield ray
        finally:
            _episode_cluster = previous


def episode_cluster() -> Any:
    """The ray module while :func:`episodes_on` is active in this process, else None."""
    return _episode_cluster


def cluster_cpus(ray: Any) -> int:
    """The CPUs of the connected cluster (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def run_tasks(ray: Any, fn: Callable[[Any], Any], items: Iterable[Any], num_cpus: float = 1,
              on_result: Callable[[Any], None] | None = None) -> list[Any]:
    """``fn(item)`` for each item as one Ray task each (``num_cpus`` apiece), results in the items'
    order; ``on_result`` sees each result as it arrives. A failed task raises its error here
    (no retries: a task that ran part of its work is not run twice)."""
    task = ray.remote(num_cpus=num_cpus, max_retries=0)(fn)
    refs = [task.remote(item) for item in items]
    if on_result is not None:
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_result(ray.get(done[0]))
    return ray.get(refs)


# -- what a local instance listens on (Linux /proc) ----------------------------------------------
def _descendants(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        pid, ppid = int(stat.parent.name), int(text.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(pid)
    out, todo = set(), [root]
    while todo:
        pid = todo.pop()
        if pid not in out:
            out.add(pid)
            todo.extend(children.get(pid, []))
    return out


def _hex_address(text: str) -> tuple[str, int, bool]:
    """/proc/net's HOST:PORT in hex -> (address, port, is loopback); an IPv4-mapped IPv6 address as ::ffff:A.B.C.D."""
    import ipaddress

    host, port = text.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        ip = ipaddress.IPv4Address(raw[::-1])
        return str(ip), int(port, 16), ip.is_loopback
    ip6 = ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))  # four little-endian words
    if ip6.ipv4_mapped is not None:
        return f"::ffff:{ip6.ipv4_mapped}", int(port, 16), ip6.ipv4_mapped.is_loopback
    return str(ip6), int(port, 16), ip6.is_loopback


def listening_sockets(root: int | None = None) -> list[dict]:
    """The TCP sockets listening (and UDP sockets bound) in process ``root`` (default: this one,
    the driver that started Ray) and all its descendants, the Ray servers among them:
    [{"pid", "process", "proto", "address", "port", "loopback"}]. Linux only."""
    pids = _descendants(os.getpid() if root is None else root)
    inodes: dict[str, int] = {}
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                try:
                    target = os.readlink(fd)
                except OSError:
                    continue
                if target.startswith("socket:["):
                    inodes[target[8:-1]] = pid
        except OSError:
            continue
    out = []
    for proto, listen_state in (("tcp", "0A"), ("tcp6", "0A"), ("udp", None), ("udp6", None)):
        try:
            lines = Path(f"/proc/net/{proto}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if (listen_state is not None and cols[3] != listen_state) or cols[9] not in inodes:
                continue
            ip, port, loopback = _hex_address(cols[1])
            pid = inodes[cols[9]]
            try:
                name = Path(f"/proc/{pid}/comm").read_text().strip()
            except OSError:
                name = "?"
            out.append({"pid": pid, "process": name, "proto": proto, "address": ip, "port": port, "loopback": loopback})
    return sorted(out, key=lambda s: (s["process"], s["port"]))
