"""Which cycle a ``BOARD_COMMAND`` answers, from its 4-bit tag: :class:`CommandCycles`.

The board answers feedback frames in order, one command each, and a command cannot come
before its feedback (it may overtake it by one on python-can's virtual bus, which puts a
frame into each queue in turn).  So a command with tag t answers a cycle k with
k = t (mod 16) and ``last < k <= k_fb + 1``, where ``last`` is the cycle of the previous
command and ``k_fb`` the latest feedback the host has seen.  Usually one cycle qualifies.

When 16 or more feedbacks went by without a command, several do, and the tags cannot tell
two causes apart:

- commands were lost or never sent (a board bus-off, a dropped frame burst): the command
  answers the *latest* candidate;
- the board lags 16 or more periods behind the feedback stream (its thread or process
  descheduled while its receive queue keeps the frames, as on a loaded machine in
  realtime): the command answers the *earliest* candidate, and the board's next commands
  come in a burst while it catches up.

The latest candidate is taken (a *jump*), and the jump is kept as a hypothesis.  A
lagging board refutes it: catching up, its commands, filed on from the jump, run ahead
of the feedback the host has seen, which no command can.  A command filed
:data:`AHEAD_PROOF` or more cycles ahead of ``k_fb + 1`` proves the jump 16 cycles too
far: everything filed since the jump moves 16 cycles back, as often as the proof holds
(never further back than the earliest candidate).  A jump no command has refuted within
:data:`JUMP_EXPIRY` commands per candidate is taken as lost commands for good; every jump that still
had earlier candidates is reported (:meth:`CommandCycles.jumps_report`), so a verdict
after one can name this harness ambiguity as the possible cause.

Measured (``tests/bench/test_command_cycles.py``): a board stalled 40 periods in realtime
with its queue intact made the host file every later command 32 cycles late, 1,064
false integer-model mismatches in 3 of 3 runs; the same commands are now filed under
the cycles they answer.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["AHEAD_PROOF", "JUMP_EXPIRY", "CommandCycles", "Jump"]

#: a command filed this many cycles past k_fb + 1 cannot be (half the tag period: a wrong jump puts
#: it 16 ahead once the board has caught up, an overtake puts it at most 1 ahead)
AHEAD_PROOF = 8
#: commands after a jump, per candidate cycle it had (16 periods of lag each), without a proof that it
#: went too far: then it is taken as lost commands.  A board lagging L <= 16 (candidates) periods that
#: drains its queue r times faster than real time proves it within (L + AHEAD_PROOF + 1) r / (r - 1)
#: commands: 48 per candidate covers r >= 1.6
JUMP_EXPIRY = 48


@dataclass
class Jump:
    """One filing on the latest of several candidate cycles: ``index`` into the command list, the
    number of ``earlier`` candidates (16 cycles apart) still possible, the cycles ``moved`` back
    since, the commands filed since (``age``) and the age at which it expires."""
    index: int
    earlier: int
    moved: int = 0
    age: int = 0
    expiry: int = 0

    def __post_init__(self):
        self.expiry = self.expiry or JUMP_EXPIRY * (self.earlier + 1)


class CommandCycles:
    """Files commands under their cycle: :meth:`file` appends ``(k, *entry)`` to the list it is given
    and may move the entries filed since an unproven jump 16 cycles back (see the module)."""

    def __init__(self) -> None:
        """One per run: no command yet."""
        self.last = -1                    # cycle of the latest command filed
        self.pending: list[Jump] = []     # jumps that a later command may still prove too far
        self.done: list[Jump] = []        # jumps resolved (no earlier candidate left) or expired

    def file(self, cmds: list, nib: int, k_fb: int, entry: tuple) -> int:
        """File one command with tag ``nib``, the host's latest feedback cycle being ``k_fb`` (-1: none
        yet): appends ``(k,) + entry`` to ``cmds``; returns the cycle of the latest command."""
        last = self.last
        k = last + (((nib - last) & 0xF) or 16)          # the earliest candidate
        if k_fb >= 0:
            k_tag = k_fb + 1 - ((k_fb + 1 - nib) & 0xF)   # the latest candidate
            if k_tag > k:
                self.pending.append(Jump(len(cmds), (k_tag - k) >> 4))
                k = k_tag
        cmds.append((k,) + tuple(entry))
        self.last = k
        self._age()
        while k_fb >= 0 and self.last >= k_fb + 1 + AHEAD_PROOF and self.pending:
            self._move_back(cmds, self.pending[-1])
        return self.last

    def _age(self) -> None:
        for j in self.pending:
            j.age += 1
        expired = [j for j in self.pending if j.age > j.expiry]
        for j in expired:
            self.pending.remove(j)
            self.done.append(j)

    def _move_back(self, cmds: list, j: Jump) -> None:
        """The latest jump went 16 cycles too far: move everything filed since it 16 cycles back."""
        for i in range(j.index, len(cmds)):
            c = cmds[i]
            cmds[i] = (c[0] - 16,) + c[1:]
        self.last -= 16
        j.earlier -= 1
        j.moved += 16
        if j.earlier == 0:
            self.done.append(self.pending.pop())

    def jumps_report(self, cmds: list) -> list[dict]:
        """Every jump of the run: the cycle its command is filed under, the cycles it was moved back
        (a lagging board proved), and the earlier candidates left unrefuted (0: no ambiguity left)."""
        return [{"cycle": cmds[j.index][0] if j.index < len(cmds) else None, "moved_back": j.moved,
                 "earlier_candidates": j.earlier}
                for j in sorted(self.done + self.pending, key=lambda j: j.index)]
