"""Bus factory and the loopback transports of the bench.

Nodes never construct a transport themselves: they get a ``can.BusABC`` from
:func:`make_bus` (python-can's own configuration rules) or any object with
python-can's ``send(msg)`` / ``recv(timeout)`` / ``shutdown()``, e.g. a
fault-injecting wrapper or the serial link's bus (:mod:`hil.serial`).

Configuration, the python-can way (later sources fill in what earlier ones leave open):

1. explicit arguments / CLI flags ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``,
   ``--bus-kwargs k=v ...`` (python-can's :func:`can.cli.add_bus_arguments`);
2. ``--can-config FILE`` (a python-can config file, section ``[default]`` or ``--can-context``);
3. the environment ``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG``;
4. python-can's config files (``~/can.conf``, ``/etc/can.conf``, ``~/.canrc``, ...).

Loopback only: every host a bus would connect to -- a URL channel (``ws://``,
``socket://``, ``rfc2217://``: the ``remote``, ``slcan``, ``serial`` ... interfaces) or a host
keyword (``socketcand`` ``host=``) -- must be 127.0.0.0/8, ``::1`` or ``localhost``, unless
``--allow-remote`` (or ``BACKLASH_HIL_ALLOW_REMOTE=1``) lifts the rule explicitly.

Transports on this machine, which has no SocketCAN: ``udp_loopback``
(:mod:`hil.wire.udp_loopback`, hub-less, authenticated per bus) and the loopback hub:
:func:`start_hub` runs ``python -m hil.wire.transport hub``, python-can-remote's websocket
server with a ``virtual`` bus behind it, bound to **127.0.0.1 only** (python-can-remote's
own CLI defaults to 0.0.0.0; a bench must never listen on other interfaces).  Clients use
``interface="remote", channel="ws://127.0.0.1:PORT/"``.
"""
from __future__ import annotations

import argparse
import ipaddress
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

import can

from hil.wire.udp_loopback import (LOOPBACK, LoopbackUdpBus, free_udp_block,  # noqa: F401  (re-exported)
                                   new_udp_channel, parse_channel)

__all__ = ["LOOPBACK", "ALLOW_REMOTE_ENV", "HOST_KWARGS", "add_bus_arguments", "bus_config_from_args", "make_bus",
           "bus_from_args", "check_bus_hosts", "check_loopback_url", "url_host", "describe_bus", "set_rt_priority",
           "LoopbackUdpBus", "free_udp_block", "new_udp_channel", "parse_channel", "Hub", "start_hub", "serve_hub"]

ALLOW_REMOTE_ENV = "BACKLASH_HIL_ALLOW_REMOTE"


def add_bus_arguments(parser: argparse.ArgumentParser, *, prefix: str | None = None) -> None:
    """Add python-can's bus options plus ``--can-config FILE``, ``--can-context NAME`` and ``--allow-remote``."""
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
    g.add_argument(f"{opt}allow-remote", dest=f"{dest}allow_remote", action=_AllowRemote, nargs=0, default=False,
                   help="let URL-based transports (ws://, socket://, rfc2217://, a --serial URL, socketcand "
                        "host=...) reach hosts other than the loopback interface (default: refused)")


class _AllowRemote(argparse.Action):
    """``--allow-remote``: true on the namespace, and ``BACKLASH_HIL_ALLOW_REMOTE=1`` for this process and its
    children, so that every URL check (the bus, a ``--serial`` URL, the nodes a runner starts) honours it."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, True)
        os.environ[ALLOW_REMOTE_ENV] = "1"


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
    cfg["_allow_remote"] = bool(getattr(args, p + "allow_remote", False))
    return cfg


#: bus keyword arguments that name a host to connect to (python-can's socketcand, ...)
HOST_KWARGS = ("host", "hostname", "ip", "ip_address", "address", "server")


def make_bus(interface: str | None = None, channel: Any = None, bitrate: int | None = None, *,
             config_file: str | None = None, context: str | None = None, allow_remote: bool = False,
             **kwargs: Any) -> can.BusABC:
    """Open a python-can bus: ``can.Bus(interface=..., channel=..., bitrate=..., **kwargs)``.

    Arguments left ``None`` come from ``config_file`` (if given) and then from
    python-can's usual sources (CAN_* environment, config files).  Every host the bus
    would connect to -- a URL channel (``ws://``, ``socket://``, ``rfc2217://``, ...) or a
    host keyword (``socketcand`` ``host=``) -- must be on the loopback interface unless
    ``allow_remote`` (``--allow-remote``) says otherwise (see :func:`check_loopback_url`).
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
    if cfg.get("interface") == "udp_multicast":
        raise ValueError("the udp_multicast interface sends to a multicast group; the bench does not use it "
                         "(use udp_loopback, or the loopback hub: interface=remote, channel=ws://127.0.0.1:PORT/)")
    check_bus_hosts(cfg, allow_remote=allow_remote)
    return can.Bus(**cfg)


def check_bus_hosts(cfg: dict, *, allow_remote: bool = False) -> None:
    """Refuse a bus configuration that would connect to a non-loopback host (module doc)."""
    ch = cfg.get("channel")
    if isinstance(ch, str) and "://" in ch:
        check_loopback_url(ch, allow_remote=allow_remote)
    elif cfg.get("interface") == "remote" and ch is not None:      # a bare host:port
        check_loopback_url(f"ws://{ch}", allow_remote=allow_remote, what=f"remote channel {ch!r}")
    for key in HOST_KWARGS:
        if cfg.get(key) not in (None, ""):
            check_loopback_url(f"{cfg.get('interface')}://{cfg[key]}", allow_remote=allow_remote,
                               what=f"{cfg.get('interface')} {key}={cfg[key]}")


def bus_from_args(args: argparse.Namespace, *, prefix: str | None = None, **overrides: Any) -> can.BusABC:
    """:func:`make_bus` from the options :func:`add_bus_arguments` added."""
    cfg = bus_config_from_args(args, prefix=prefix)
    config_file = cfg.pop("_config_file")
    context = cfg.pop("_context")
    allow_remote = cfg.pop("_allow_remote")
    cfg.update({k: v for k, v in overrides.items() if v is not None})
    return make_bus(config_file=config_file, context=context, allow_remote=allow_remote, **cfg)


def describe_bus(bus) -> str:
    return str(getattr(bus, "channel_info", None) or type(bus).__name__)


def url_host(url: str) -> str:
    """The host part of ``scheme://host:port/...`` (brackets of an IPv6 literal removed)."""
    rest = url.split("://", 1)[-1].split("/", 1)[0].rsplit("@", 1)[-1]
    if rest.startswith("["):
        return rest[1:].split("]", 1)[0]
    if rest.count(":") > 1:            # a bare IPv6 literal without a port
        return rest
    return rest.rsplit(":", 1)[0] if ":" in rest else rest


def check_loopback_url(url: str, *, allow_remote: bool = False, what: str | None = None) -> None:
    """Refuse a URL whose host is not on the loopback interface (127.0.0.0/8, ::1, localhost).

    ``loop://`` and other host-less URLs pass.  ``allow_remote=True`` (the ``--allow-remote``
    flag) or the environment ``BACKLASH_HIL_ALLOW_REMOTE=1`` lifts the rule explicitly.
    """
    if allow_remote or os.environ.get(ALLOW_REMOTE_ENV) == "1":
        return
    if url.split("://", 1)[0] in ("loop", "spy", "alt", "hwgrep") or "://" not in url:
        return
    host = url_host(url)
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = host == "localhost"
    if not ok:
        raise ValueError(f"the bench only connects to the loopback interface (127.0.0.1), got "
                         f"{what or repr(url)}; pass --allow-remote to reach another host")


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
# the hub-less loopback bus (hil.wire.udp_loopback), registered as python-can interface ``udp_loopback``
# ----------------------------------------------------------------------------------------------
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
