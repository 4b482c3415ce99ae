"""Faults on the bench: injection wrappers around a node's bus and the babbling node
(:mod:`hil.faults.injection`), the judgement of one run against the fault-free baseline --
detected, reported, safe, recovered (:mod:`hil.faults.assessment`) -- and the campaign with its
table (:mod:`hil.faults.campaign`).  Criteria: ``docs/faults.md``.
"""
