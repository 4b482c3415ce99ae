"""Bus factory and the loopback transport of the bench.

Nodes never construct a transport themselves: they get a ``can.BusABC`` from
:func:`make_bus` (python-can's own configuration rules) or any object with
python-can's ``send(msg)`` / ``recv(timeout)`` / ``shutdown()``, e.g. a
fault-injecting wrapper or a serial transport (later issues).

Configuration, the python-can way (later sources fill in what earlier ones leave open):

1. explicit arguments / CLI flags ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``,
   ``--bus-kwargs k=v ...`` (python-can's :func:`can.cli.add_bus_arguments`);
2. ``--can-config FILE`` (a python-can config file, section ``[default]`` or ``--can-context``);
3. the environment ``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG``;
4. python-can's config files (``~/can.conf``, ``/etc/can.conf``, ``~/.canrc``, ...).

Loopback hub: this machine has no SocketCAN, so separate processes share a
bus through python-can-remote's websocket server with a ``virtual`` bus
behind it.  :func:`start_hub` runs ``python -m hil.wire.transport hub`` which binds
**127.0.0.1 only** (python-can-remote's own CLI defaults to 0.0.0.0; a bench
must never listen on other interfaces).  Clients use
``interface="remote", channel="ws://127.0.0.1:PORT/"``.
"""
from __future__ import annotations

import argparse
import ipaddress
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from typing import Any

import can

LOOPBACK = "127.0.0.1"


def add_bus_arguments(parser: argparse.ArgumentParser, *, prefix: str | None = None) -> None:
    """Add python-can's bus options plus ``--can-config FILE`` and ``--can-context NAME``."""
    from can.cli import add_bus_arguments as _add
    _add(parser, prefix=prefix)
    dest = f"{prefix}_" if prefix else ""
    opt = f"--{prefix}-" if prefix else "--"
    g = parser.add_argument_group("python-can configuration file")
    g.add_argument(f"{opt}can-config", dest=f"{dest}can_config", metavar="FILE", default=None,
                   help="python-can config file to read (default: python-can's own search: "
                        "~/can.conf, /etc/can.conf, ~/.canrc, then CAN_* environment)")
    g.add_argument(f"{opt}can-context", dest=f"{dest}can_context", metavar="NAME", default=None,
                   help="section of the python-can config file (python-can 'context')")


def bus_config_from_args(args: argparse.Namespace, *, prefix: str | None = None) -> dict:
    """The explicit bus keyword arguments found on ``args`` (absent flags are left to python-can)."""
    cfg: dict[str, Any] = {}
    p = f"{prefix}_" if prefix else ""
    for key in ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing", "can_filters"):
        if hasattr(args, p + key):
            cfg[key] = getattr(args, p + key)
    if hasattr(args, p + "bus_kwargs"):
        cfg.update(getattr(args, p + "bus_kwargs"))
    cfg["_config_file"] = getattr(args, p + "can_config", None)
    cfg["_context"] = getattr(args, p + "can_context", None)
    return cfg


def make_bus(interface: str | None = None, channel: Any = None, bitrate: int | None = None, *,
             config_file: str | None = None, context: str | None = None, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus: ``can.Bus(interface=..., channel=..., bitrate=..., **kwargs)``.

    Arguments left ``None`` come from ``config_file`` (if given) and then from
    python-can's usual sources (CAN_* environment, config files).  A ``remote``
    channel must point at a loopback address (see :func:`check_loopback_url`).
    """
    explicit = {k: v for k, v in dict(interface=interface, channel=channel, bitrate=bitrate).items()
                if v is not None}
    explicit.update(kwargs)
    if config_file is not None:
        if not os.path.isfile(config_file):
            raise FileNotFoundError(f"python-can config file not found: {config_file}")
        cfg = can.util.load_config(path=config_file, config=explicit, context=context)
    elif context is not None:
        cfg = can.util.load_config(config=explicit, context=context)
    else:
        cfg = can.util.load_config(config=explicit)
    if cfg.get("interface") == "remote":
        check_loopback_url(str(cfg.get("channel", "")))
    if cfg.get("interface") == "udp_multicast":
        raise ValueError("the udp_multicast interface sends to a multicast group; the bench does not use it "
                         "(use the loopback hub: interface=remote, channel=ws://127.0.0.1:PORT/)")
    return can.Bus(**cfg)


def bus_from_args(args: argparse.Namespace, *, prefix: str | None = None, **overrides: Any) -> can.BusABC:
    """:func:`make_bus` from the options :func:`add_bus_arguments` added."""
    cfg = bus_config_from_args(args, prefix=prefix)
    config_file = cfg.pop("_config_file")
    context = cfg.pop("_context")
    cfg.update({k: v for k, v in overrides.items() if v is not None})
    return make_bus(config_file=config_file, context=context, **cfg)


def describe_bus(bus) -> str:
    return str(getattr(bus, "channel_info", None) or type(bus).__name__)


def check_loopback_url(url: str) -> None:
    """Refuse a remote-bus URL that is not on the loopback interface."""
    rest = url.split("://", 1)[-1]
    host = rest.split("/", 1)[0].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"the bench only talks to a loopback hub (127.0.0.1), got {url!r}")


def set_rt_priority(priority: int | None) -> None:
    """Run the calling thread SCHED_FIFO at ``priority`` (1..99); None: leave the scheduler alone.

    For ``realtime`` benches on a general-purpose kernel; needs CAP_SYS_NICE (root or
    ``ulimit -r``).  Raises ValueError with the reason when the kernel refuses.
    """
    if priority is None:
        return
    if not 1 <= int(priority) <= 99:
        raise ValueError(f"realtime priority must be 1..99, got {priority!r}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (PermissionError, OSError, AttributeError) as e:
        raise ValueError(f"cannot switch to SCHED_FIFO priority {priority}: {e} "
                         f"(needs CAP_SYS_NICE / an rtprio limit)") from None


# ----------------------------------------------------------------------------------------------
# a hub-less loopback bus: UDP datagrams among a block of ports on 127.0.0.1
# ----------------------------------------------------------------------------------------------
class LoopbackUdpBus(can.BusABC):
    """python-can bus over UDP on 127.0.0.1 among up to ``slots`` peers, without a hub.

    ``channel="127.0.0.1:PORT"``: each bus binds the first free port of
    PORT..PORT+slots-1 and sends every frame to all the other ports of the block
    (one datagram each; ports nobody holds simply drop it).  Frames from one sender
    stay in order (loopback UDP).  No echo to the sender, no hub process, nothing
    leaves 127.0.0.1.  Registered as the python-can interface ``udp_loopback``.
    """

    _FMT = struct.Struct("<dIBB8s")        # timestamp, arbitration id, dlc, flags, data

    def __init__(self, channel: str = "127.0.0.1:47100", slots: int = 4, rcvbuf: int = 4 << 20, **kwargs):
        host, _, port = str(channel).rpartition(":")
        host = host or LOOPBACK
        if not ipaddress.ip_address(host).is_loopback:
            raise ValueError(f"udp_loopback binds loopback addresses only, got {host!r}")
        base, slots = int(port), int(slots)
        if not 2 <= slots <= 64 or not 1024 <= base <= 65535 - slots:
            raise ValueError(f"udp_loopback needs 2..64 slots above port 1024, got {channel!r}, slots={slots}")
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
        for p in range(base, base + slots):
            try:
                self._sock.bind((host, p))
                break
            except OSError:
                continue
        else:
            self._sock.close()
            raise ValueError(f"udp_loopback: all {slots} ports from {base} are taken on {host}")
        self.port = p
        self._peers = [(host, q) for q in range(base, base + slots) if q != p]
        self.channel_info = f"udp_loopback {host}:{base}+{slots} (port {p})"
        self.channel = channel
        super().__init__(channel=channel, **kwargs)

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        flags = (1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0) | \
            (4 if msg.is_error_frame else 0)
        ts = msg.timestamp if msg.timestamp else time.time()
        pkt = self._FMT.pack(ts, msg.arbitration_id, msg.dlc, flags, bytes(msg.data))
        sendto = self._sock.sendto
        for peer in self._peers:
            try:
                sendto(pkt, peer)
            except ConnectionRefusedError:      # an ICMP from an earlier datagram to a free port
                pass

    def _recv_internal(self, timeout: float | None):
        sock = self._sock
        if timeout is not None and timeout <= 0:
            r, _, _ = select.select([sock], [], [], 0)
        else:
            r, _, _ = select.select([sock], [], [], timeout)
        if not r:
            return None, False
        while True:
            try:
                pkt = sock.recv(64)
                break
            except ConnectionRefusedError:
                continue
        if len(pkt) != self._FMT.size:
            return None, False
        ts, fid, dlc, flags, data = self._FMT.unpack(pkt)
        n = min(dlc, 8)
        return can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=bool(flags & 1),
                           is_remote_frame=bool(flags & 2), is_error_frame=bool(flags & 4),
                           dlc=dlc, data=data[:n], is_rx=True), False

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()


def _register_udp_loopback() -> None:
    """Make ``interface="udp_loopback"`` known to python-can (the entry point does it when installed)."""
    from can import interfaces
    if "udp_loopback" not in interfaces.BACKENDS:
        interfaces.BACKENDS["udp_loopback"] = ("hil.wire.transport", "LoopbackUdpBus")
        valid = frozenset(interfaces.VALID_INTERFACES | {"udp_loopback"})
        # python-can copies the set into several modules at import time
        interfaces.VALID_INTERFACES = valid
        can.VALID_INTERFACES = valid
        can.util.VALID_INTERFACES = valid


_register_udp_loopback()


def free_udp_block(slots: int = 4, lo: int = 40000, hi: int = 60000) -> int:
    """A base port whose ``slots`` UDP ports on 127.0.0.1 are all free right now."""
    import random
    for _ in range(200):
        base = random.randrange(lo, hi - slots)
        socks = []
        try:
            for p in range(base, base + slots):
                s_ = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s_)
                s_.bind((LOOPBACK, p))
            return base
        except OSError:
            continue
        finally:
            for s_ in socks:
                s_.close()
    raise RuntimeError("no free block of UDP ports on 127.0.0.1")


# ----------------------------------------------------------------------------------------------
# the loopback hub (python-can-remote server, bound to 127.0.0.1, virtual bus behind it)
# ----------------------------------------------------------------------------------------------
class Hub:
    """A running hub subprocess; ``url`` is the channel for ``interface="remote"``."""

    def __init__(self, proc: subprocess.Popen, url: str):
        self.proc = proc
        self.url = url

    def bus(self, **kwargs) -> can.BusABC:
        return make_bus(interface="remote", channel=self.url, **kwargs)

    def close(self, timeout: float = 5.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        if self.proc.stdout:
            self.proc.stdout.close()

    def __enter__(self) -> "Hub":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start_hub(port: int = 0, channel: str = "backlash-hil", timeout: float = 20.0,
              log_path: str | None = None, rt_priority: int | None = None) -> Hub:
    """Start ``python -m hil.wire.transport hub`` on 127.0.0.1 and wait until it listens.

    ``port=0`` lets the OS choose a free port (the hub reports it).
    """
    cmd = [sys.executable, "-m", "hil.wire.transport", "hub", "--port", str(port), "--hub-channel", channel]
    if rt_priority is not None:
        cmd += ["--rt-priority", str(rt_priority)]
    err = open(log_path, "w") if log_path else subprocess.DEVNULL
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
    if log_path:
        err.close()
    deadline = time.monotonic() + timeout
    line = ""
    result: list[str] = []

    def _read():
        result.append(proc.stdout.readline())
    t = threading.Thread(target=_read, daemon=True)
    t.start()
    t.join(max(0.0, deadline - time.monotonic()))
    if result:
        line = result[0].strip()
    if not line.startswith("LISTENING "):
        proc.kill()
        proc.wait()
        raise RuntimeError(f"loopback hub did not start (got {line!r}); see {log_path or 'stderr'}")
    return Hub(proc, line.split(" ", 1)[1])


def serve_hub(port: int = 0, channel: str = "backlash-hil", host: str = LOOPBACK,
              rt_priority: int | None = None) -> None:
    """Run python-can-remote's server on ``host`` (loopback only) with a virtual bus; blocks."""
    if not ipaddress.ip_address(host).is_loopback:
        raise ValueError(f"the hub binds loopback addresses only, got {host!r}")
    import logging
    from can_remote import RemoteServer
    set_rt_priority(rt_priority)          # inherited by the server's client threads
    logging.basicConfig(level=logging.WARNING, format="hub %(levelname)s %(message)s")
    server = RemoteServer(host, port, interface="virtual", channel=channel)
    stop = threading.Event()

    def _term(signum, frame):
        stop.set()
        threading.Thread(target=server.shutdown, daemon=True).start()
    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    parent = os.getppid()

    def _watch_parent():          # never outlive the process that started the hub
        while not stop.wait(0.5):
            if os.getppid() != parent:
                _term(None, None)
                return
    threading.Thread(target=_watch_parent, daemon=True).start()
    print(f"LISTENING ws://{host}:{server.server_port}/", flush=True)
    try:
        server.serve_forever(poll_interval=0.1)
    finally:
        server.server_close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.wire.transport",
                                 description="Loopback CAN hub for the bench (python-can-remote server on "
                                             "127.0.0.1 with a virtual bus behind it).")
    sub = ap.add_subparsers(dest="cmd", required=True)
    h = sub.add_parser("hub", help="serve a loopback hub until SIGINT/SIGTERM")
    h.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1 (0: any free port)")
    h.add_argument("--hub-channel", default="backlash-hil", help="name of the virtual bus behind the hub")
    h.add_argument("--rt-priority", type=int, metavar="P", help="SCHED_FIFO priority (needs CAP_SYS_NICE)")
    args = ap.parse_args(argv)
    serve_hub(args.port, args.hub_channel, rt_priority=args.rt_priority)
    return 0


if __name__ == "__main__":
    sys.exit(main())
