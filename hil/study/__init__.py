"""Studies built on :mod:`hil.sim`: the paper study (:mod:`hil.study.paper`), its figures
(:mod:`hil.study.figures`) and the claim-by-claim summary against the paper
(:mod:`hil.study.summary`).  Results go to a folder: ``results.json``, ``summary.md``, PNGs.
"""
