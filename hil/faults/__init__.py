"""Faults on the bench: injection wrappers around a bus, the babbling node, the run of one
fault against the fault-free baseline, its assessment (detected, reported, safe, recovered)
and the campaign table (:mod:`hil.faults.campaign`).  Criteria: ``docs/faults.md``.
"""
