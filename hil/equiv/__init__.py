"""Trust in the integer board: the fixed-point model against the float reference, with
tolerances derived from the error bounds (never from the results), golden vectors for ports and
the static range analysis of every operation.  :mod:`~hil.equiv.equivalence` runs the whole check
from its parts: the two boards built from the parameters (:mod:`~hil.equiv.boards`), the
tolerances and judging (:mod:`~hil.equiv.tolerance`), the open-loop stimuli
(:mod:`~hil.equiv.stimuli`), both boards on the same counts (:mod:`~hil.equiv.open_loop`), each
board on its own float plant (:mod:`~hil.equiv.closed_loop`, with the shadow replay
:mod:`~hil.equiv.replay` that the bench shares); :mod:`~hil.equiv.vectors` writes and replays the
golden vectors, :mod:`~hil.equiv.range_analysis` bounds every intermediate for any int32 input.
It depends on :mod:`hil.sim` and the firmware model only, never on the bench.
"""
