"""Project-wide pytest configuration.

The ``vcan`` marker (declared in pyproject.toml) marks tests that need a SocketCAN
``vcan0``/``vcan1``.  Where this machine has them (a Linux box with ``modprobe vcan``,
or inside the QEMU guest of ``tools/vcan-guest``) they run.  Where it has none (this CI
host, WSL2, Docker Desktop, hosted runners) they are *deselected*, never skipped: the
summary line says "N deselected", and ``tests/test_vcan_guest.py`` runs exactly these
tests inside the guest and fails if they fail.  Selecting them explicitly with
``-m vcan`` on a host without vcan runs them, so they fail with a clear message.

The ``slow`` marker keeps long runs (soak and repeat runs) out of the default command; they
are deselected unless a ``-m`` expression is given: ``.ci/run`` runs ``-m slow`` after the
default suite.  Tests that need what pip cannot install carry ``@pytest.mark.needs(...)``
(plugin :mod:`hil.pytest_needs`, registry :mod:`hil.sysdeps`).
"""
from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

VCAN_INTERFACES = ("vcan0", "vcan1")


def have_socketcan(iface: str = "vcan0") -> bool:
    """True if a raw CAN socket can be bound to ``iface`` on this kernel."""
    if not hasattr(socket, "AF_CAN") or not Path(f"/sys/class/net/{iface}").exists():
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((iface,))
        return True
    except OSError:
        return False


def pytest_report_header(config):
    if have_socketcan():
        where = "inside the vcan guest" if os.environ.get("VCAN_GUEST") else "on this host"
        return f"socketcan: vcan0 available {where}: vcan tests run here"
    return ("socketcan: no vcan0 on this kernel: vcan tests are deselected here and run "
            "inside the QEMU guest by tests/test_vcan_guest.py (docs/socketcan-ci.md)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("markexpr"):
        return
    vcan_here = have_socketcan()
    chosen, dropped = [], []
    for item in items:
        drop = item.get_closest_marker("slow") or (not vcan_here and item.get_closest_marker("vcan"))
        (dropped if drop else chosen).append(item)
    if dropped:
        config.hook.pytest_deselected(items=dropped)
        items[:] = chosen


@pytest.fixture
def vcan_channel() -> str:
    """``vcan0``, or a failure telling how to get SocketCAN (never a skip)."""
    if not have_socketcan("vcan0"):
        pytest.fail("no SocketCAN vcan0 here: run these tests through tools/vcan-guest "
                    "(docs/socketcan-ci.md) or `sudo modprobe vcan && sudo ip link add vcan0 "
                    "type vcan && sudo ip link set vcan0 up`", pytrace=False)
    return "vcan0"


@pytest.fixture
def vcan_channel2(vcan_channel) -> str:
    if not have_socketcan("vcan1"):
        pytest.fail("no SocketCAN vcan1 here (tools/vcan-guest brings up vcan0 and vcan1)",
                    pytrace=False)
    return "vcan1"


#: pytester runs the pytest-plugin tests (tests/test_plugin*.py) in subprocesses
pytest_plugins = ["pytester"]
