"""The CAN <-> UART bridge of the bench: :class:`Bridge` relays the board's frames.

:class:`Bridge` relays between a CAN bus (any python-can interface) and a host-side
:class:`~hil.serial.serial_bus.SerialBus`: frames the board consumes go down, frames the
board sends come up, everything else is left alone.  It keeps the link statistics and
latencies (:meth:`Bridge.report`, :class:`hil.serial.stats.BridgeStats`).

Frame handling: :meth:`Bridge._relay_down` takes each frame received from the CAN bus
(CAN -> UART), :meth:`Bridge._relay_up` each frame the board sent (UART -> CAN).  With a SecOC
key (``secoc``) the run control first passes :class:`hil.serial.run_control.RunControlGate`.

Threads: a bridge runs two relay threads (CAN -> UART, UART -> CAN), each
blocked in I/O almost all of the time.  Times are ``time.perf_counter`` seconds.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Collection

import can

from hil.serial.link import DOWN, MessageType
from hil.serial.port import POLL_S
from hil.serial.run_control import RunControlGate
from hil.serial.serial_bus import ROLE_HOST, SerialBus
from hil.serial.stats import BridgeStats

__all__ = ["Bridge"]

log = logging.getLogger(__name__)


class Bridge:
    """Relay between ``can_bus`` (python-can) and ``link`` (a host-side :class:`SerialBus`).

    Down: every CAN frame that :class:`~hil.serial.link.LinkMap` sends to the
    board is written to the UART as is; up: every frame the board sends is put
    on the CAN bus as is.  The E2E protection (CRC-8, alive counter) travels
    inside the payload end to end: the bridge does not check or rewrite it.

    Latencies: ``latency_board`` = FEEDBACK of tag k written to the UART ->
    COMMAND with tag k decoded (board + link round trip); ``latency_down`` /
    ``latency_up`` = the bridge's own forwarding time per frame;
    ``latency_cycle`` = what the bridge adds to one lockstep cycle: forwarding
    FEEDBACK k down plus forwarding COMMAND k up.
    ``silence_s``: the board counts as silent after this long without a frame
    while feedback flows (logged, counted in ``board_silences``).

    ``journal=True`` (PIL runs) records which FEEDBACK each COMMAND answers, exactly: the
    board's link ``ack`` is the seq of the frame it was handling when it answered, and the
    bridge knows which FEEDBACK (n-th forwarded, counted from 0) it sent under that seq.
    :attr:`journal` gets one ``(n or None, CMD_Tag)`` per COMMAND relayed up, in order
    (None: the ack names no FEEDBACK, e.g. a command released by a late SETPOINT).  Unlike
    the 4-bit cycle tag it does not alias when the board falls more than 16 periods behind.

    ``forward`` (PIL runs): the DBC names of the DOWN messages to relay; the other DOWN frames
    (ones that board does not use, e.g. PLANT_MOTOR for the PIL firmware) are counted in
    ``filtered`` and not written.  None (``backlash-hil bridge``): every DOWN frame, as the DBC says.
    """

    def __init__(self, can_bus, link: SerialBus, silence_s: float = 0.05, journal: bool = False,
                 forward: Collection[str] | None = None, secoc=None):
        if link.role != ROLE_HOST:
            raise ValueError("the bridge needs the host side of the serial link (role='host')")
        self.can_bus = can_bus
        self.link = link
        self.silence_s = float(silence_s)
        self.stats = BridgeStats()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._fb_sent: dict[int, float] = {}             # FEEDBACK tag -> time written
        self._fb_fwd: dict[int, tuple] = {}              # tag -> (0 down | 1 up, forwarding time) half done
        self._cycle_lock = threading.Lock()
        self._board_seen = False
        self._last_up = time.perf_counter()
        self._last_down_fb = 0.0
        self._cmd_id = link.link.by_type[MessageType.COMMAND].frame_id
        self._fb_id = link.link.by_type[MessageType.FEEDBACK].frame_id
        if forward is not None:
            names = {e.name: e.frame_id for e in link.link.entries(DOWN)}
            unknown = set(forward) - set(names)
            if unknown:
                raise ValueError(f"forward: {sorted(unknown)} are not messages the link sends to the board")
            self._forward = {names[n] for n in forward}
        else:
            self._forward = None
        self.journal: list[tuple[int | None, int]] | None = [] if journal else None
        self._n_fb = 0                                   # FEEDBACK frames forwarded so far
        self._fb_of_frame: dict[int, int] = {}           # unwrapped link seq -> n of the FEEDBACK sent under it
        self._journal_lock = threading.Lock()            # _fb_of_frame is shared by the two relay threads
        self._sent_abs = -1                              # unwrapped seq of the last frame sent down
        self._ack_abs: int | None = None                 # unwrapped ack of the last COMMAND
        # SecOC (a key): run control only from an authenticated HOST_HEARTBEAT_SEC (hil.serial.run_control)
        self.gate = RunControlGate(secoc) if secoc is not None else None
        link.on_hello = self._on_hello
        link.on_frame = self._on_frame

    # ------------------------------------------------------------------ callbacks
    def _on_hello(self, frame) -> None:
        """A HELLO after the board was already heard from (HELLO or any frame) is a board reset."""
        if self._board_seen:
            self.stats.board_resets += 1
            log.warning("bridge: board reset (HELLO, reset #%d)", self.stats.board_resets)
        self._board_seen = True
        self._fb_sent.clear()

    def _on_frame(self, frame, t: float) -> None:
        self._last_up = t
        self._board_seen = True
        if self.stats.silent_since is not None:
            log.warning("bridge: board answering again after %.3f s", t - self.stats.silent_since)
            self.stats.silent_since = None
        if frame.type == MessageType.COMMAND and len(frame.payload) >= 2:
            t0 = self._fb_sent.pop(frame.payload[1] >> 4, None)     # CMD_Tag echoes FB_Tag (DBC)
            if t0 is not None:
                self.stats.latency_board.add(t - t0)
            if self.journal is not None:
                tag = frame.payload[1] >> 4
                n = self._journal_ack(frame.ack)
                # a command for another cycle than the frame handled (lockstep: a pending step released)
                self.journal.append((n if n is not None and n & 0xF == tag else None, tag))

    # ------------------------------------------------------------------ relays
    def _down_loop(self) -> None:
        """CAN -> UART thread: every frame received from the CAN bus goes to :meth:`_relay_down`."""
        while not self._stop.is_set():
            try:
                msg = self.can_bus.recv(POLL_S)
            except can.CanError as e:
                log.warning("bridge: CAN receive error: %s", e)
                time.sleep(POLL_S)
                continue
            now = time.perf_counter()
            if msg is None:
                self._check_silence(now)
                continue
            self._relay_down(msg, now)

    def _relay_down(self, msg: can.Message, now: float) -> None:
        """One frame received from the CAN bus at ``now`` [s, perf_counter]: written to the UART if
        the board consumes it (and ``forward`` lets it through), else counted and dropped."""
        st = self.stats
        if self.gate is not None:
            msg = self.gate.admit(msg)
            if msg is None:
                return
        e = self.link.link.by_id.get(msg.arbitration_id)
        if e is None or e.direction != DOWN or msg.is_extended_id or msg.is_remote_frame \
                or msg.is_error_frame:
            st.ignored += 1
            return
        if self._forward is not None and msg.arbitration_id not in self._forward:
            st.filtered += 1
            return
        data = bytes(msg.data)
        is_fb = msg.arbitration_id == self._fb_id and len(data) >= 2
        if is_fb:
            # feedback flows whether or not the UART takes it: a board whose link is down (QEMU killed)
            # is silent too (the write failing used to hide that, in 1 of 5 killed runs under load)
            self._last_down_fb = now
            # stamped before the write: the board may answer before send_raw returns
            self._fb_sent[data[1] >> 4] = time.perf_counter()      # FB_Tag (DBC: byte 1 bits 4..7)
            if len(self._fb_sent) > 16:
                try:
                    self._fb_sent.pop(next(iter(self._fb_sent)), None)
                except (RuntimeError, StopIteration):      # the up thread popped meanwhile
                    pass
        seq = self.link.send_raw(e.mtype, data, None if self.journal is None else
                                 (self._journal_fb if is_fb else self._journal_other))
        t1 = time.perf_counter()
        if seq is not None:
            st.down += 1
            st.latency_down.add(t1 - now)
            if is_fb:
                self._cycle_part(data[1] >> 4, t1 - now, 0)
        if is_fb:
            self._check_silence(t1)

    def _journal_sent(self, seq: int) -> int:
        self._sent_abs += (seq - self._sent_abs) & 0xFF or 256
        return self._sent_abs

    def _journal_fb(self, seq: int) -> None:
        with self._journal_lock:           # the CAN -> UART thread writes, the UART -> CAN thread reads
            self._fb_of_frame[self._journal_sent(seq)] = self._n_fb
        self._n_fb += 1

    def _journal_other(self, seq: int) -> None:
        self._journal_sent(seq)

    def _journal_ack(self, ack: int) -> int | None:
        """The FEEDBACK (n) a command's ack names.  The board handles frames in order, so acks
        never go back: unwrapped against the last one (the first against the newest frame sent),
        the 8-bit seq does not alias however far the board falls behind.  The first is taken as the
        encoder's own count (its seq starts at 0 when the link opens): the board's first answer comes
        within 256 frames of that."""
        last = self._ack_abs
        a = ack if last is None else last + ((ack - last) & 0xFF)
        self._ack_abs = a
        with self._journal_lock:
            for old in [f for f in self._fb_of_frame if f < a]:     # answered or passed: never named again
                del self._fb_of_frame[old]
            return self._fb_of_frame.get(a)

    def _check_silence(self, now: float) -> None:
        st = self.stats
        if st.silent_since is None and self._last_down_fb > self._last_up \
                and now - self._last_up > self.silence_s and now - self._last_down_fb < 1.0:
            st.silent_since = self._last_up
            st.board_silences += 1
            log.warning("bridge: board silent for %.3f s while feedback flows (link %s)",
                        now - self._last_up, "up" if self.link.connected else "down")

    def _up_loop(self) -> None:
        """UART -> CAN thread: every frame the board sends goes to :meth:`_relay_up`."""
        while not self._stop.is_set():
            msg = self.link.recv(POLL_S)
            if msg is None:
                continue
            self._relay_up(msg)

    def _relay_up(self, msg: can.Message) -> None:
        """One frame from the board (decoded by the serial bus): put on the CAN bus as is."""
        st = self.stats
        t0 = time.perf_counter()
        try:
            self.can_bus.send(msg)
        except can.CanError as e:
            st.can_send_errors += 1
            log.warning("bridge: CAN send failed: %s", e)
            return
        st.up += 1
        dt = time.perf_counter() - t0
        st.latency_up.add(dt)
        if msg.arbitration_id == self._cmd_id and len(msg.data) >= 2:
            self._cycle_part(msg.data[1] >> 4, dt, 1)       # CMD_Tag echoes FB_Tag

    def _cycle_part(self, tag: int, dt: float, which: int) -> None:
        """Join the down (0) and up (1) forwarding times of cycle ``tag``, whichever comes first."""
        with self._cycle_lock:
            part = self._fb_fwd.pop(tag, None)
            if part is not None and part[0] != which:
                self.stats.latency_cycle.add(part[1] + dt)
            else:
                self._fb_fwd[tag] = (which, dt)

    # ------------------------------------------------------------------ control
    def start(self) -> "Bridge":
        for name, fn in (("bridge-down", self._down_loop), ("bridge-up", self._up_loop)):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        log.info("bridge: %s <-> %s", getattr(self.can_bus, "channel_info", self.can_bus), self.link.channel_info)
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout)
        self._threads.clear()

    def __enter__(self) -> "Bridge":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def report(self) -> dict:
        st = self.stats
        return {"frames_down": st.down, "frames_up": st.up, "ignored": st.ignored, "filtered": st.filtered,
                "can_send_errors": st.can_send_errors, "board_resets": st.board_resets,
                "board_silences": st.board_silences, "board_silent": st.silent_since is not None,
                "latency_board": st.latency_board.as_dict(), "latency_down": st.latency_down.as_dict(),
                "latency_up": st.latency_up.as_dict(), "latency_cycle": st.latency_cycle.as_dict(),
                "link": self.link.stats(), **({"secoc": self.gate.report()} if self.gate is not None else {})}

    def format_report(self) -> str:
        st = self.stats
        ls = self.link.stats()
        return "\n".join([
            f"bridge {self.link.url}: {st.down} frames down, {st.up} up, {st.ignored} CAN frames not for the board",
            f"  link rx: {ls['rx_frames']} frames, {ls['rx_crc_errors']} CRC errors, "
            f"{ls['rx_framing_errors']} framing errors, {ls['rx_resyncs']} resyncs, "
            f"{ls['rx_frames_lost']} lost by seq, {ls['rx_overflows']} overflows",
            f"  link tx: {ls['tx_frames']} frames, {ls['tx_dropped']} dropped ({ls['tx_timeouts']} write timeouts)",
            f"  connection: {'up' if ls['connected'] else 'DOWN'}, {ls['opens']} opens, "
            f"{ls['disconnects']} disconnects, {ls['open_failures']} failed opens; board resets "
            f"{st.board_resets}, silences {st.board_silences}",
            f"  latency board round trip: {st.latency_board.format()}",
            f"  latency bridge down:      {st.latency_down.format()}",
            f"  latency bridge up:        {st.latency_up.format()}",
            f"  bridge added per cycle:   {st.latency_cycle.format()}",
        ])
