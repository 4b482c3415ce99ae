"""QEMU board launcher: the PIL firmware on ``qemu-system-arm -M mps2-an386``, UART0 on a TCP socket.

:class:`QemuBoard` starts QEMU as a child process with UART0 on
``tcp:127.0.0.1:PORT,server=on,wait=on,nodelay=on`` (loopback only; ``wait=on`` holds the
guest until the host connects, so no byte is lost; ``nodelay=on`` avoids a 44 ms Nagle stall
per round trip) and, by default, ``-icount shift=10`` (exact instruction counts from SysTick,
docs/pil.md).  The child

* never outlives this process: ``PR_SET_PDEATHSIG`` = SIGKILL is set in ``preexec_fn``
  (prctl through ctypes), so even a SIGKILL of the parent kills QEMU; the death signal
  follows the *thread* that forked, so start QEMU from a thread that lives as long as the
  run (the main thread in the CLI);
* runs in its own session, so a Ctrl-C in the terminal reaches this process only, which then
  stops QEMU cleanly (:meth:`stop`: SIGTERM, then SIGKILL after ``timeout``).

``url`` is the ``socket://127.0.0.1:PORT`` the host side opens (``SerialBus`` retries until
QEMU listens).  :meth:`kill` is a board loss (SIGKILL), for the fault tests.
"""
from __future__ import annotations

import ctypes
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

__all__ = ["QEMU", "MACHINE", "QEMU_INSTALL", "PR_SET_PDEATHSIG", "find_qemu", "free_port", "QemuBoard"]

QEMU = "qemu-system-arm"
MACHINE = "mps2-an386"
QEMU_INSTALL = "apt-get install -y qemu-system-arm"
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:          # runs in the child between fork and exec
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def find_qemu() -> str:
    exe = shutil.which(QEMU)
    if not exe:
        raise FileNotFoundError(f"no {QEMU} on PATH: {QEMU_INSTALL}")
    return exe


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (QEMU binds it a few ms later; a clash fails the start)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class QemuBoard:
    """One QEMU guest running ``elf`` (see the module docstring).

    Args: elf = firmware image; icount_shift = ``-icount shift=N`` (None: no icount, SysTick then
    follows host time); port = TCP port on 127.0.0.1 (default: a free one); log = file for QEMU's
    stdout/stderr (default: discarded).
    """

    def __init__(self, elf: str | Path, *, icount_shift: int | None = 10, port: int | None = None,
                 log: str | Path | None = None):
        self.elf = Path(elf)
        if not self.elf.is_file():
            raise FileNotFoundError(f"firmware image not found: {self.elf}")
        self.icount_shift = icount_shift
        self.port = port
        self.log = Path(log) if log else None
        self.proc: subprocess.Popen | None = None
        self.t_spawn: float | None = None

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def command(self) -> list[str]:
        cmd = [find_qemu(), "-M", MACHINE, "-display", "none", "-monitor", "none", "-nodefaults",
               "-kernel", str(self.elf),
               "-serial", f"tcp:127.0.0.1:{self.port},server=on,wait=on,nodelay=on"]
        if self.icount_shift is not None:
            cmd += ["-icount", f"shift={int(self.icount_shift)}"]
        return cmd

    def start(self) -> "QemuBoard":
        if self.proc is not None:
            raise RuntimeError("QEMU board already started")
        if self.port is None:
            self.port = free_port()
        out = open(self.log, "wb") if self.log else subprocess.DEVNULL
        try:
            self.t_spawn = time.perf_counter()
            self.proc = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                                         preexec_fn=_die_with_parent, start_new_session=True)
        finally:
            if out is not subprocess.DEVNULL:
                out.close()
        return self

    def wait_listening(self, timeout: float = 5.0) -> None:
        """Until QEMU accepts on the port (without connecting: a connect would consume wait=on)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"QEMU exited with {self.proc.returncode} before listening"
                                   + (f" (log {self.log})" if self.log else ""))
            if _listening(self.port):
                return
            time.sleep(0.005)
        raise RuntimeError(f"QEMU did not listen on 127.0.0.1:{self.port} within {timeout:g} s")

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 2.0) -> int | None:
        """SIGTERM (QEMU exits 0 in a few ms), SIGKILL after ``timeout``; returns the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout)
        return p.returncode

    def kill(self) -> None:
        """A board loss: SIGKILL, no goodbye."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

    def __enter__(self) -> "QemuBoard":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _listening(port: int) -> bool:
    """True if a socket listens on 127.0.0.1:port (from /proc/net/tcp, state 0A = LISTEN)."""
    try:
        rows = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        return True                      # cannot tell: let the caller's connect retry decide
    want = f"0100007F:{port:04X}"
    return any(r.split()[1] == want and r.split()[3] == "0A" for r in rows if len(r.split()) > 3)
