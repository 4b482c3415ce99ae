"""Trust in the integer board: fixed-point against float equivalence with derived
tolerances (:mod:`hil.equiv.equivalence`), golden vectors for ports
(:mod:`hil.equiv.vectors`) and the static range analysis of every signal
(:mod:`hil.equiv.range_analysis`).  It depends on :mod:`hil.sim` and the firmware model only.
"""
