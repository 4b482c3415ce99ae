"""udp_loopback as an authenticated, counted, python-can-conformant bus; the loopback-only rule for
every URL-based transport (issue 13 items 3, 4, 9, 12)."""
from __future__ import annotations

import argparse
import os
import socket
import struct
import subprocess
import sys
import time

import can
import pytest

from hil.wire import transport as T
from hil.wire import udp_loopback as U

KEY = "ab" * 32


def _buses(n: int, slots: int = 4, **kw):
    base = T.free_udp_block(slots=slots)
    return base, [T.make_bus(interface="udp_loopback", channel=f"127.0.0.1:{base}+{slots}", **kw)
                  for _ in range(n)]


def _close(buses):
    for b in buses:
        b.shutdown()


def _frame(i=0x123, data=b"\x01\x02"):
    return can.Message(arbitration_id=i, data=data, is_extended_id=False)


def _datagram(fid=0x110, data=b"\x00" * 7, ts=None, tag=b""):
    return struct.pack("<BdIBBB", 2, time.time() if ts is None else ts, fid, len(data), 0, len(data)) + data + tag


def test_a_foreign_datagram_is_counted_and_dropped():
    base, (a, b) = _buses(2, secret=KEY)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    inside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        inside.bind(("127.0.0.1", base + 3))          # an attacker on the free slot of the block
        spoof.sendto(_datagram(), ("127.0.0.1", b.port))                     # outside the block
        inside.sendto(_datagram(tag=b"\x00" * 8), ("127.0.0.1", b.port))       # in the block, bad tag
        inside.sendto(struct.pack("<dIBB8s", time.time(), 0x701, 4, 0, b"\x02" * 8), ("127.0.0.1", b.port))
        a.send(_frame())
        r = b.recv(2.0)
        assert r is not None and r.arbitration_id == 0x123        # the peer's frame comes through ...
        assert b.recv(0.3) is None                                 # ... nothing else does
        assert b.rx_stats["foreign"] == 2 and b.rx_stats["bad_size"] == 1 and b.rx_stats["received"] == 1
        assert "authenticated" in b.channel_info
    finally:
        spoof.close()
        inside.close()
        _close([a, b])


def test_the_runner_channel_secret_reaches_children_and_shuts_out_others():
    ch = U.new_udp_channel(slots=4)
    base = U.parse_channel(ch)[1]
    assert f"{U.SECRET_ENV}_{base}" in os.environ
    host = T.make_bus(interface="udp_loopback", channel=ch)
    code = ("import can, hil.wire.transport as T, sys;"
            "b = T.make_bus(interface='udp_loopback', channel=sys.argv[1]);"
            "b.send(can.Message(arbitration_id=int(sys.argv[2], 0), data=b'', is_extended_id=False));"
            "b.shutdown()")
    try:
        env_child = dict(os.environ)
        env_other = {k: v for k, v in os.environ.items() if not k.startswith(U.SECRET_ENV)}
        subprocess.run([sys.executable, "-c", code, ch, "0x11"], env=env_child, check=True, timeout=60)
        subprocess.run([sys.executable, "-c", code, ch, "0x22"], env=env_other, check=True, timeout=60)
        got = []
        while (m := host.recv(1.0)) is not None:
            got.append(m.arbitration_id)
        assert got == [0x11]
        assert host.rx_stats["foreign"] == 1
    finally:
        host.shutdown()
        del os.environ[f"{U.SECRET_ENV}_{base}"]


def test_wrong_size_and_bad_timestamp_datagrams_are_counted():
    base, (b,) = _buses(1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", base + 1))
        for pkt in (b"", b"\x02" * 5, _datagram() + b"\x00", _datagram()[:-1]):
            s.sendto(pkt, ("127.0.0.1", b.port))
        for ts in (float("nan"), float("inf"), -1.0, 1e300):
            s.sendto(_datagram(ts=ts), ("127.0.0.1", b.port))
        s.sendto(_datagram(), ("127.0.0.1", b.port))
        r = b.recv(2.0)
        assert r is not None and r.arbitration_id == 0x110 and len(r.data) == 7
        assert b.recv(0.2) is None
        assert b.rx_stats["bad_size"] == 4 and b.rx_stats["bad_timestamp"] == 4
    finally:
        s.close()
        b.shutdown()


def test_kernel_drops_are_read_from_so_rxq_ovfl():
    base, (a, b) = _buses(2, rcvbuf=4096)
    try:
        for i in range(3000):
            a.send(_frame(i & 0x7FF))
        n = 0
        while b.recv(0.2) is not None:
            n += 1
        assert 0 < n < 3000
        a.send(_frame())                  # the kernel stamps its drop count on the next datagram queued
        assert b.recv(2.0) is not None
        assert b.rx_stats["kernel_drops"] == 3000 - n
    finally:
        _close([a, b])


def test_the_peer_count_is_configurable_for_more_observers():
    base, buses = _buses(6, slots=6)
    try:
        assert sorted(b.port for b in buses) == list(range(base, base + 6))
        buses[0].send(_frame())
        for b in buses[1:]:
            assert b.recv(2.0).arbitration_id == 0x123
        with pytest.raises(ValueError, match=r"all 6 ports .* taken .*\+8"):
            T.make_bus(interface="udp_loopback", channel=f"127.0.0.1:{base}+6")
        with pytest.raises(ValueError, match="disagrees"):
            T.make_bus(interface="udp_loopback", channel=f"127.0.0.1:{base}+6", slots=4)
    finally:
        _close(buses)


def test_fd_frames_are_carried_on_an_fd_bus_and_refused_on_a_classic_one():
    base, (a, b) = _buses(2, fd=True)
    try:
        data = bytes(range(64))
        a.send(can.Message(arbitration_id=0x321, data=data, is_fd=True, bitrate_switch=True, is_extended_id=False))
        r = b.recv(2.0)
        assert r.is_fd and r.bitrate_switch and bytes(r.data) == data and r.dlc == 64
        assert a.protocol == can.CanProtocol.CAN_FD
    finally:
        _close([a, b])
    base, (c, d) = _buses(2)
    try:
        with pytest.raises(can.CanOperationError, match="FD frame on a classic"):
            c.send(can.Message(arbitration_id=0x321, data=b"\x00" * 12, is_fd=True, is_extended_id=False))
        assert d.recv(0.2) is None
    finally:
        _close([c, d])


def test_receive_own_messages_is_honoured():
    base, (a, b) = _buses(2, receive_own_messages=True)
    try:
        a.send(_frame(0x55, b"\x09"))
        own = a.recv(1.0)
        assert own is not None and own.arbitration_id == 0x55 and not own.is_rx
        assert b.recv(1.0).is_rx
    finally:
        _close([a, b])
    base, (c, d) = _buses(2)
    try:
        c.send(_frame())
        assert c.recv(0.1) is None                       # default: no echo, as before
    finally:
        _close([c, d])


def _ipv6_loopback() -> bool:
    try:
        s = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        s.bind(("::1", 0))
        s.close()
        return True
    except OSError:
        return False


def test_ipv6_loopback_is_served_or_named_never_all_ports_taken():
    base = T.free_udp_block(slots=4)
    try:
        a = T.make_bus(interface="udp_loopback", channel=f"[::1]:{base}")
    except ValueError as e:
        assert not _ipv6_loopback() and "taken" not in str(e) and "::1" in str(e)
        return
    b = T.make_bus(interface="udp_loopback", channel=f"::1:{base}")
    try:
        a.send(_frame())
        assert b.recv(2.0).arbitration_id == 0x123
    finally:
        _close([a, b])


@pytest.mark.parametrize("cfg", [
    dict(interface="slcan", channel="socket://192.0.2.2:5000"),
    dict(interface="serial", channel="rfc2217://192.0.2.2:4000"),
    dict(interface="socketcand", channel="vcan0", host="192.0.2.2", port=29536),
    dict(interface="remote", channel="ws://[2001:db8::1]:54701/"),
    dict(interface="slcan", channel="socket://example.org:5000"),
    dict(interface="remote", channel="10.0.0.5:54701"),
])
def test_every_url_transport_refuses_non_loopback_hosts(cfg):
    with pytest.raises(ValueError, match="loopback.*--allow-remote"):
        T.make_bus(**cfg)
    T.check_bus_hosts(cfg, allow_remote=True)                 # the explicit opt-in lifts the rule


def test_loopback_urls_pass_and_the_cli_has_allow_remote(monkeypatch):
    monkeypatch.setenv(T.ALLOW_REMOTE_ENV, "0")           # restored (removed) after the test
    for url in ("socket://127.0.0.1:5000", "rfc2217://localhost:1", "ws://[::1]:5/", "loop://"):
        T.check_loopback_url(url)
    ap = argparse.ArgumentParser()
    T.add_bus_arguments(ap)
    args = ap.parse_args(["-i", "slcan", "-c", "socket://192.0.2.2:5000"])
    assert T.bus_config_from_args(args)["_allow_remote"] is False
    with pytest.raises(ValueError, match="--allow-remote"):
        T.bus_from_args(args)
    args = ap.parse_args(["-i", "slcan", "-c", "socket://192.0.2.2:5000", "--allow-remote"])
    assert T.bus_config_from_args(args)["_allow_remote"] is True


def test_an_observer_joins_an_authenticated_channel_with_the_secret_file(tmp_path):
    key = tmp_path / "bus.key"
    ch = U.new_udp_channel(slots=6, secret_file=key)
    base = U.parse_channel(ch)[1]
    assert oct(key.stat().st_mode & 0o777) == "0o600"
    saved = os.environ.pop(f"{U.SECRET_ENV}_{base}")            # the observer is not a child of the runner
    try:
        with pytest.raises(ValueError, match="cannot read the secret file"):
            T.make_bus(interface="udp_loopback", channel=ch, secret_file=str(tmp_path / "nope"))
        observer = T.make_bus(interface="udp_loopback", channel=ch, secret_file=str(key))
        stranger = T.make_bus(interface="udp_loopback", channel=ch)
        node = T.make_bus(interface="udp_loopback", channel=ch, secret=saved)
        try:
            node.send(_frame(0x100))
            stranger.send(_frame(0x666))
            assert observer.recv(2.0).arbitration_id == 0x100
            assert observer.recv(0.3) is None and observer.rx_stats["foreign"] == 1
        finally:
            _close([observer, stranger, node])
    finally:
        os.environ[f"{U.SECRET_ENV}_{base}"] = saved
        del os.environ[f"{U.SECRET_ENV}_{base}"]


def test_a_frame_queued_behind_dropped_datagrams_is_returned_by_one_nonblocking_recv():
    base, (a, b) = _buses(2, secret=KEY)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(50):
            s.sendto(_datagram(), ("127.0.0.1", b.port))          # foreign: outside the block
        a.send(_frame(0x77))
        time.sleep(0.2)
        r = b.recv(0.0)
        assert r is not None and r.arbitration_id == 0x77 and b.rx_stats["foreign"] == 50
    finally:
        s.close()
        _close([a, b])


def test_a_serial_url_off_loopback_is_refused_and_allow_remote_reaches_it(monkeypatch):
    from hil.serial.port import open_port
    monkeypatch.setenv(T.ALLOW_REMOTE_ENV, "0")           # restored (removed) after the test
    for url in ("rfc2217://192.0.2.2:4000", "socket://192.0.2.2:4000"):
        with pytest.raises(ValueError, match="--allow-remote"):
            open_port(url, 115200)
    ap = argparse.ArgumentParser()
    T.add_bus_arguments(ap)
    ap.parse_args(["--allow-remote"])
    assert os.environ[T.ALLOW_REMOTE_ENV] == "1"            # every later check of this process honours it
    T.check_loopback_url("rfc2217://192.0.2.2:4000")


def test_two_can_logger_observers_join_a_run_channel_beside_three_nodes(tmp_path):
    """python-can's own tool as observers: 3 bench buses + 2 ``python -m can.logger`` on one run channel."""
    key = tmp_path / "bus.key"
    ch = U.new_udp_channel(secret_file=key)
    base = U.parse_channel(ch)[1]
    nodes = [T.make_bus(interface="udp_loopback", channel=ch) for _ in range(3)]
    env = {k: v for k, v in os.environ.items() if not k.startswith(U.SECRET_ENV)}
    logs = [tmp_path / f"obs{i}.log" for i in (1, 2)]
    procs = [subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "udp_loopback", "-c", ch,
                               "--bus-kwargs", f"secret_file={key}", "-f", str(f)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for f in logs]
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not all(f.exists() for f in logs):   # the loggers are up
            time.sleep(0.2)
        time.sleep(1.0)
        for i in range(50):
            nodes[i % 3].send(_frame(0x100 + i))
        time.sleep(1.0)
    finally:
        for p in procs:
            p.send_signal(2)
        for p in procs:
            p.wait(30)
        _close(nodes)
        del os.environ[f"{U.SECRET_ENV}_{base}"]
    for f in logs:
        ids = [int(line.split()[2].split("#")[0], 16) for line in f.read_text().splitlines()]
        assert sorted(ids) == [0x100 + i for i in range(50)]


def test_a_stranger_flooding_run_control_frames_into_a_udp_run_changes_nothing(tmp_path, monkeypatch):
    """Issue 13 item 3: one STOP heartbeat reset both nodes mid-run and a PS_Cycle + 20000 re-anchored the
    host.  Now a process without the run's secret floods both (valid E2E) and the run passes untouched."""
    import threading

    from hil.bench.runner import Processes, run_bench
    from hil.params import Params
    from hil.wire import protocol as P
    picked, done = [], threading.Event()
    real = T.new_udp_channel

    def spy(*a, **kw):
        ch = real(*a, **kw)
        picked.append(ch)
        return ch
    monkeypatch.setattr(T, "new_udp_channel", spy)
    proto = P.default_protocol()
    tx = P.Sender(proto, ["HOST_HEARTBEAT", "PLANT_STATUS"])
    sent = []

    def stranger():
        while not picked and not done.is_set():
            time.sleep(0.01)
        if not picked:
            return
        bus = U.LoopbackUdpBus(channel=picked[0], secret="00" * 32)      # not the run's secret
        try:
            while not done.is_set():
                for state in (P.STATE_STOP, P.STATE_RUN):
                    bus.send(can.Message(arbitration_id=proto.ID_HOST_HB, is_extended_id=False,
                                         data=tx.pack("HOST_HEARTBEAT", state, 1)))
                bus.send(can.Message(arbitration_id=proto.ID_STATUS, is_extended_id=False,
                                     data=tx.pack("PLANT_STATUS", 0, 0, 0, 20000)))
                sent.append(3)
                time.sleep(0.002)
        finally:
            bus.shutdown()
    t = threading.Thread(target=stranger, daemon=True)
    t.start()
    try:
        res = run_bench(Params(), Processes(transport="udp"), tmp_path, n_cycles=3000, record=False)
    finally:
        done.set()
        t.join(10)
    assert sum(sent) > 300
    assert res.passed, [c for c in res.results["checks"] if not c["ok"]]
    assert res.results["nodes"]["host"]["accepted"] > 0
