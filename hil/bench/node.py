"""The node base of the bench: what the plant, the board and the host have in common.

:class:`Node` sends frames with error counting (a send the bus refuses, e.g. bus-off,
is counted in ``tx_errors``, never fatal), sends its heartbeat every 100 ms, serves
frames in a loop under an optional SCHED_FIFO priority with the garbage collector
paused (:func:`gc_paused`), and turns the host heartbeat into RUN and STOP edges
(:meth:`Node.on_run_edge`, :meth:`Node.on_stop_edge`).  Receive counters are per run:
:meth:`Node.begin_run_counters` (called on every run start) folds the last run's counts
into :attr:`Node.rx_lifetime` and starts from zero, so a bad frame in one run does not
fail the next one against the same long-lived node (issue 13 item 2).

With a SecOC key (``secoc``, :class:`hil.wire.secoc.SecOC`) the host sends
``HOST_HEARTBEAT_SEC`` instead of ``HOST_HEARTBEAT``, and the plant and the board act only on
an authenticated, fresh one (:meth:`Node.on_run_control`); the frames they refuse are counted
in :attr:`Node.secoc_stats` and reported on their SECOC diagnostic page.

A subclass names its heartbeat (``HEARTBEAT``) and implements :meth:`Node.on_frame` and,
if it needs to act between frames, :meth:`Node.on_poll`.
"""
from __future__ import annotations

import contextlib
import gc
import threading
import time
from typing import Iterator

import can

from hil.wire import protocol as P
from hil.wire.secoc import PLAIN_RUN_CONTROL, SECURED_RUN_CONTROL, SecocStats

__all__ = ["Node", "gc_paused", "HEARTBEAT_S"]

#: heartbeat period [s] of every node (the DBC's cycle time of the *_HEARTBEAT frames)
HEARTBEAT_S = 0.1


def _fold_into(life, cur) -> None:
    """Add the counters of ``cur`` to ``life`` (two counter dataclasses of one kind, ``as_dict`` fields)."""
    for name, v in cur.as_dict().items():
        setattr(life, name, getattr(life, name) + v)


@contextlib.contextmanager
def gc_paused(freeze: bool = True) -> Iterator[None]:
    """No collector pauses inside: collect (and freeze, moving today's objects out of its reach), disable;
    re-enable on exit if it was enabled.  Nested use is harmless."""
    was = gc.isenabled()
    if freeze:
        gc.collect()
        gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


class Node:
    """A bench node on ``bus`` (anything with python-can's ``send``/``recv``/``shutdown``).

    ``HEARTBEAT``: the name of the node's heartbeat message in the DBC.  ``state`` is the
    node state sent in it (``hil.wire.protocol.STATE_*``).
    """
    HEARTBEAT = ""
    #: whether any frame counts as activity for ``idle_timeout`` (the plant counts only runs)
    ACTIVE_ON_FRAME = True

    def __init__(self, bus, proto: P.Protocol | None, *, tx: list[str], rx: list[str],
                 stop_event: threading.Event | None = None, rt_priority: int | None = None,
                 idle_timeout: float | None = None, runs: int | None = None, secoc=None):
        self.bus = bus
        self.proto = proto or P.default_protocol()
        self.secoc = secoc
        if secoc is not None:
            if self.HEARTBEAT == PLAIN_RUN_CONTROL:       # the host: send the secured heartbeat instead
                self.HEARTBEAT = SECURED_RUN_CONTROL
                tx = [SECURED_RUN_CONTROL if n == PLAIN_RUN_CONTROL else n for n in tx]
            if PLAIN_RUN_CONTROL in rx:                   # a node run by the host: accept the secured one too
                rx = [*rx, SECURED_RUN_CONTROL]
        self.tx = P.Sender(self.proto, tx)
        secured = {SECURED_RUN_CONTROL: secoc} if secoc is not None and SECURED_RUN_CONTROL in rx else None
        self.rx = P.Receiver(self.proto, rx, secured=secured)
        self.rx_lifetime = P.RxStats()          # counts of the finished runs (and before the first)
        self.secoc_lifetime = SecocStats()
        self.stop_event = stop_event or threading.Event()
        self.rt_priority = rt_priority
        self.idle_timeout = idle_timeout
        self.runs = runs
        self.runs_done = 0
        self.state = P.STATE_READY
        self.tx_errors = 0
        self._host_state: int | None = None
        self._t_boot = self._t_active = time.monotonic()
        self._t_hb = 0.0
        self._hb_id = self.proto.spec(self.HEARTBEAT).frame_id if self.HEARTBEAT else None

    # ------------------------------------------------------------------ sending
    def _send(self, frame_id: int, data: bytes) -> None:
        self._send_msg(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def _send_msg(self, msg) -> None:
        try:
            self.bus.send(msg)
        except can.CanError:
            self.count_tx_error()          # bus-off, full queue: counted, never fatal

    def count_tx_error(self) -> None:
        self.tx_errors += 1

    def _heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._t_hb >= HEARTBEAT_S:
            self._t_hb = now
            up = min(int(now - self._t_boot), 0xFFFF)
            if self.HEARTBEAT == SECURED_RUN_CONTROL:
                data = self.tx.pack_secured(self.HEARTBEAT, self.state, self.secoc, up)
            else:
                data = self.tx.pack(self.HEARTBEAT, self.state, up)
            self._send(self._hb_id, data)

    # ------------------------------------------------------------------ run control
    @property
    def secoc_stats(self) -> SecocStats:
        """This run's SecOC counters (all zero without a key)."""
        return self.secoc.stats if self.secoc is not None else SecocStats()

    def on_run_control(self, name: str, nib: int, data) -> None:
        """A host heartbeat that passed the E2E checks (``name`` plain or secured, ``data`` its bytes).

        Without a key only ``HOST_HEARTBEAT`` counts.  With one, only ``HOST_HEARTBEAT_SEC`` (the
        receiver has verified its authenticator and freshness); a plain one is counted as
        unauthenticated and ignored."""
        sec = self.secoc
        if sec is None:
            if name == PLAIN_RUN_CONTROL:
                self.on_host_state(nib)
        elif name != SECURED_RUN_CONTROL:
            sec.stats.unauthenticated += 1
        else:
            self.on_host_state(nib)

    def on_host_state(self, state: int) -> None:
        """A valid host heartbeat: call the RUN / STOP edge handlers on a change of the host's state."""
        prev = self._host_state
        self._host_state = state
        if state == P.STATE_RUN and prev != P.STATE_RUN:
            self.on_run_edge()
        elif state == P.STATE_STOP and prev != P.STATE_STOP:
            self.on_stop_edge()

    def on_run_edge(self) -> None:
        """The host went to RUN."""

    def on_stop_edge(self) -> None:
        """The host went to STOP."""

    def begin_run_counters(self) -> None:
        """Per-run receive counters: fold the current ones into :attr:`rx_lifetime`, start from zero."""
        _fold_into(self.rx_lifetime, self.rx.stats)
        self.rx.stats = P.RxStats()
        if self.secoc is not None:
            _fold_into(self.secoc_lifetime, self.secoc.stats)
            self.secoc.stats = SecocStats()

    def rx_totals(self) -> dict:
        """Lifetime receive counters (every run and the idle time between) of this node."""
        cur = self.rx.stats.as_dict()
        return {k: v + cur[k] for k, v in self.rx_lifetime.as_dict().items()}

    def end_run(self) -> None:
        """Count a finished run; the last one of ``runs`` ends :meth:`serve`."""
        self.runs_done += 1

    @property
    def done(self) -> bool:
        """The last of ``runs`` runs is over."""
        return self.runs is not None and self.runs_done >= self.runs

    # ------------------------------------------------------------------ serving
    def poll_timeout(self) -> float:
        return 0.05

    def on_frame(self, msg) -> None:
        raise NotImplementedError

    def on_poll(self, now: float) -> None:
        """Called after every receive (a frame or a timeout); ``now`` is time.monotonic()."""

    def on_serve_end(self) -> None:
        """Called once when :meth:`serve` returns (the bus may be gone already)."""

    def serve(self) -> None:
        """Serve frames until ``stop_event``, the last of ``runs`` runs, or ``idle_timeout`` without a frame."""
        from hil.wire.transport import set_rt_priority
        set_rt_priority(self.rt_priority)
        recv = self.bus.recv
        on_frame = self.on_frame
        self._heartbeat(force=True)
        self._t_active = time.monotonic()
        active_on_frame = self.ACTIVE_ON_FRAME
        try:
            with gc_paused():
                while not self.stop_event.is_set() and not self.done:
                    msg = recv(self.poll_timeout())
                    now = time.monotonic()
                    if msg is not None:
                        on_frame(msg)
                        if active_on_frame:
                            self._t_active = now
                    self.on_poll(now)
                    if now - self._t_hb >= HEARTBEAT_S:
                        self._heartbeat()
                    if self.idle_timeout is not None and time.monotonic() - self._t_active > self.idle_timeout:
                        break
        finally:
            self.on_serve_end()
