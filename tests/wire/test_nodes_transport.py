"""Bus factory (python-can configuration rules) and the loopback hub."""
from __future__ import annotations

import argparse

import can
import pytest

from hil.wire import transport as T


def _channel(bus) -> str:
    return str(bus.channel_info)


def test_make_bus_explicit_arguments():
    b = T.make_bus(interface="virtual", channel="explicit-chan")
    try:
        assert "explicit-chan" in _channel(b)
    finally:
        b.shutdown()


def test_make_bus_takes_the_can_environment(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "env-chan")
    b = T.make_bus()
    try:
        assert "env-chan" in _channel(b)
    finally:
        b.shutdown()
    # explicit flags win over the environment
    b = T.make_bus(channel="flag-chan")
    try:
        assert "flag-chan" in _channel(b)
    finally:
        b.shutdown()


def test_make_bus_reads_a_python_can_config_file_and_context(tmp_path, monkeypatch):
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    cfg = tmp_path / "can.conf"
    cfg.write_text("[default]\ninterface = virtual\nchannel = file-chan\n\n"
                   "[bench]\ninterface = virtual\nchannel = ctx-chan\n")
    b = T.make_bus(config_file=str(cfg))
    try:
        assert "file-chan" in _channel(b)
    finally:
        b.shutdown()
    b = T.make_bus(config_file=str(cfg), context="bench")
    try:
        assert "ctx-chan" in _channel(b)
    finally:
        b.shutdown()
    with pytest.raises(FileNotFoundError):
        T.make_bus(config_file=str(tmp_path / "missing.conf"))


def test_cli_flags_are_python_cans_own():
    ap = argparse.ArgumentParser()
    T.add_bus_arguments(ap)
    args = ap.parse_args(["-i", "virtual", "-c", "cli-chan", "-b", "1000000"])
    b = T.bus_from_args(args)
    try:
        assert "cli-chan" in _channel(b)
    finally:
        b.shutdown()


def test_non_loopback_transports_are_refused():
    for url in ("ws://10.0.0.5:54701/", "ws://0.0.0.0:54701/", "ws://example.org:1/"):
        with pytest.raises(ValueError, match="loopback"):
            T.make_bus(interface="remote", channel=url)
    T.check_loopback_url("ws://127.0.0.1:54701/")
    T.check_loopback_url("ws://localhost:1/")
    with pytest.raises(ValueError, match="udp_multicast"):
        T.make_bus(interface="udp_multicast", channel="239.0.0.1")
    with pytest.raises(ValueError, match="loopback"):
        T.serve_hub(0, host="0.0.0.0")


def _listening_on(port: int) -> set[str]:
    """Local addresses listening on TCP ``port`` (from /proc/net/tcp)."""
    addrs = set()
    for path in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(path).read().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            f = ln.split()
            local, state = f[1], f[3]
            ip, p = local.rsplit(":", 1)
            if int(p, 16) == port and state == "0A":
                addrs.add(ip)
    return addrs


def test_loopback_hub_binds_127_0_0_1_and_relays_frames():
    with T.start_hub() as hub:
        assert hub.url.startswith("ws://127.0.0.1:")
        port = int(hub.url.rsplit(":", 1)[1].strip("/"))
        assert _listening_on(port) == {"0100007F"}          # 127.0.0.1, nothing else
        a, b = hub.bus(), hub.bus()
        try:
            a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
            m = b.recv(5.0)
            assert m is not None and m.arbitration_id == 0x123 and bytes(m.data) == b"\x01\x02"
            assert a.recv(0.2) is None                      # no echo to the sender
        finally:
            a.shutdown()
            b.shutdown()
    assert hub.proc.poll() is not None


def test_udp_loopback_bus_relays_among_peers_without_echo_and_stays_on_127_0_0_1():
    base = T.free_udp_block(slots=4)
    ch = f"127.0.0.1:{base}"
    buses = [T.make_bus(interface="udp_loopback", channel=ch) for _ in range(3)]
    try:
        assert sorted(b.port for b in buses) == [base, base + 1, base + 2]
        m = can.Message(arbitration_id=0x7FF, data=b"\x00\x11\x22\x33\x44\x55\x66\x77", is_extended_id=False)
        buses[0].send(m)
        for b in buses[1:]:
            r = b.recv(2.0)
            assert r is not None and r.arbitration_id == 0x7FF and bytes(r.data) == bytes(m.data)
            assert r.dlc == 8 and not r.is_extended_id
        assert buses[0].recv(0.1) is None
        # extended IDs and short frames survive the encoding
        buses[1].send(can.Message(arbitration_id=0x1ABCDE, data=b"\x05", is_extended_id=True))
        r = buses[2].recv(2.0)
        assert r.is_extended_id and r.arbitration_id == 0x1ABCDE and bytes(r.data) == b"\x05"
        # order of one sender is kept
        for i in range(200):
            buses[0].send(can.Message(arbitration_id=i, data=b"", is_extended_id=False))
        got = [buses[1].recv(2.0).arbitration_id for _ in range(200)]
        assert got == list(range(200))
    finally:
        for b in buses:
            b.shutdown()
    with pytest.raises(ValueError, match="loopback"):
        T.make_bus(interface="udp_loopback", channel=f"10.1.2.3:{base}")
