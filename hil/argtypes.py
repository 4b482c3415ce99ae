"""argparse ``type=`` functions shared by every subcommand (and by the rooms that add CLI options):
bad flags are refused while parsing.

Each function takes the flag's text and returns the value, or raises
:class:`argparse.ArgumentTypeError` with a one-line reason; argparse then names the flag
(``backlash-hil run: error: argument --rt-priority: must be an integer in 1..99, got '200'``)
and exits 2 before anything starts.  NaN and infinity are refused by every float type.
"""
from __future__ import annotations

import argparse
import math
import os
from typing import Callable

__all__ = ["REFUSED_INTERFACES", "RT_PRIORITY_MIN", "RT_PRIORITY_MAX", "finite_float", "positive_float", "MAX_SECONDS",
           "seconds", "milliseconds", "nonneg_float", "fraction", "int_range", "positive_int", "nonneg_int", "priority",
           "rt_priority_refusal", "out_dir", "new_path", "serial_port", "out_file", "in_file", "can_interface"]

#: python-can interfaces the bench refuses (``hil.wire.transport.make_bus`` says why): never offered
REFUSED_INTERFACES = ("udp_multicast",)
#: SCHED_FIFO priorities on Linux (sched_get_priority_min/max(SCHED_FIFO))
RT_PRIORITY_MIN, RT_PRIORITY_MAX = 1, 99


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def _int(text: str) -> int:
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def finite_float(text: str) -> float:
    """Any finite float (NaN and +-inf refused)."""
    return _float(text)


def positive_float(text: str) -> float:
    """A finite float > 0 (timeouts, periods, durations)."""
    v = _float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


#: the longest timeout or duration a flag takes [s]: about 11.6 days (longer is a typo, and 1e300 overflows
#: the kernel's time_t in a wait)
MAX_SECONDS = 1e6


def seconds(text: str) -> float:
    """A timeout or duration in seconds: finite, > 0 and at most MAX_SECONDS."""
    v = positive_float(text)
    if v > MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_SECONDS:g} s, got {text!r}")
    return v


def milliseconds(text: str) -> float:
    """A timeout or duration in milliseconds: finite, > 0 and at most MAX_SECONDS * 1000."""
    v = positive_float(text)
    if v > MAX_SECONDS * 1e3:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_SECONDS * 1e3:g} ms, got {text!r}")
    return v


def nonneg_float(text: str) -> float:
    """A finite float >= 0."""
    v = _float(text)
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def fraction(text: str) -> float:
    """A finite float in [0, 1] (rates)."""
    v = _float(text)
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text!r}")
    return v


def int_range(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An integer lo <= n [<= hi]; the function's name shows in argparse's messages."""
    def check(text: str) -> int:
        v = _int(text)
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(
                f"must be an integer in {lo}..{hi}, got {text!r}" if hi is not None
                else f"must be an integer >= {lo}, got {text!r}")
        return v
    check.__name__ = f"int in {lo}..{'' if hi is None else hi}"
    return check


#: an integer >= 1 (counts of cycles, runs, pages)
positive_int = int_range(1)
#: an integer >= 0
nonneg_int = int_range(0)
_in_range_priority = int_range(RT_PRIORITY_MIN, RT_PRIORITY_MAX)


def priority(text: str) -> int:
    """A SCHED_FIFO priority 1..99 that this process may use, refused up front.

    The kernel is asked in a forked child (which then exits), so the parent's scheduling is untouched.
    A node that cannot switch dies at start, and the harness would wait for its heartbeat."""
    v = _in_range_priority(text)
    reason = rt_priority_refusal(v)
    if reason:
        raise argparse.ArgumentTypeError(f"SCHED_FIFO priority {v} is not allowed here: {reason} "
                                         f"(needs CAP_SYS_NICE or `ulimit -r {v}`)")
    return v


def rt_priority_refusal(prio: int) -> str | None:
    """None if ``sched_setscheduler(SCHED_FIFO, prio)`` works for this process, else the kernel's reason."""
    if not hasattr(os, "fork") or not hasattr(os, "SCHED_FIFO"):
        return None                                       # not Linux: let the node report it
    pid = os.fork()
    if pid == 0:                                          # child: try, report by exit code, never return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            code = 0
        except PermissionError:
            code = 1
        except OSError:
            code = 2
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    code = os.waitstatus_to_exitcode(status)
    return None if code == 0 else ("operation not permitted" if code == 1 else "the kernel refused it")


def out_dir(text: str) -> str:
    """An output folder: absent (created later) or a directory; no part of it may be a file."""
    if not text:
        raise argparse.ArgumentTypeError("must not be empty")
    p = os.path.abspath(text)
    probe = p
    while probe and not os.path.lexists(probe):
        probe = os.path.dirname(probe) if os.path.dirname(probe) != probe else ""
    if probe and not os.path.isdir(probe):
        raise argparse.ArgumentTypeError(f"{text!r} is not a folder ({probe} is a file)")
    if probe and not os.access(probe, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text!r}: no permission to write in {probe}")
    return text


def new_path(text: str) -> str:
    """A path for a pty symlink: absent, or an earlier run's symlink into /dev/pts (a stale link of a
    killed board); anything else that exists is refused, so a user's file is never replaced."""
    if not text:
        raise argparse.ArgumentTypeError("must not be empty")
    if os.path.islink(text) and os.readlink(text).startswith("/dev/pts/"):
        return text
    if os.path.lexists(text):
        raise argparse.ArgumentTypeError(f"{text!r} exists; remove it or choose another path "
                                         f"(it would be replaced, and removed on exit)")
    parent = os.path.dirname(os.path.abspath(text))
    if not os.path.isdir(parent):
        raise argparse.ArgumentTypeError(f"{text!r}: folder {parent} does not exist")
    return text


def serial_port(text: str) -> str:
    """A serial URL (``socket://``, ``loop://``, ... : checked when opened) or an existing local port path."""
    if not text:
        raise argparse.ArgumentTypeError("must not be empty")
    if "://" in text or text == "pty":
        return text
    if not os.path.exists(text):
        raise argparse.ArgumentTypeError(f"no such serial port: {text}")
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a serial port")
    return text


def out_file(text: str) -> str:
    """A file to write: not a folder, in an existing folder we may write to."""
    if not text:
        raise argparse.ArgumentTypeError("must not be empty")
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file")
    parent = os.path.dirname(os.path.abspath(text))
    if not os.path.isdir(parent):
        raise argparse.ArgumentTypeError(f"{text!r}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text!r}: no permission to write in {parent}")
    return text


def in_file(text: str) -> str:
    """An existing regular file to read."""
    if not os.path.exists(text):
        raise argparse.ArgumentTypeError(f"file not found: {text}")
    if not os.path.isfile(text):
        raise argparse.ArgumentTypeError(f"{text} is not a regular file")
    return text


def can_interface(text: str) -> str:
    """A python-can interface name the bench accepts (python-can's list plus udp_loopback, less the refused)."""
    import can

    import hil.wire.transport  # noqa: F401  (registers udp_loopback with python-can)
    ok = sorted(set(can.VALID_INTERFACES) - set(REFUSED_INTERFACES))
    if text not in ok:
        raise argparse.ArgumentTypeError(f"{text!r} is not an interface the bench accepts (one of {', '.join(ok)})")
    return text
