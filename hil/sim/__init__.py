"""Closed-loop simulation of the drive and the board, and the metrics of a run.

:mod:`hil.sim.loop` builds the plant and the board from :class:`hil.params.Params` and runs
them in compiled batches (numba) or in a Python loop with any board implementation;
:mod:`hil.sim.metrics` turns a :class:`~hil.sim.loop.Trace` into the drive's figures of merit
(errors, efficiency, thrust torques), defined in ``docs/metrics.md``; :mod:`hil.sim.reference`
is the one float reference board (one clip rule: the integer board's speed-word limit) that the
simulation, the equivalence check and the bench shadow share.  No I/O lives here.
"""
