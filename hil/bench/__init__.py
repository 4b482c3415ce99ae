"""The HIL bench on a CAN bus: the node base (:mod:`hil.bench.node`) under the plant node
(:mod:`hil.bench.plant_node`, the time master; its status pages: :mod:`hil.bench.plant_status`), the board node (:mod:`hil.bench.board_node`) and
the host (:mod:`hil.bench.host`, the harness's node that streams the guidance and records what it
sees in a :mod:`hil.bench.record`); the
analysis that checks every command against the integer shadow and the float reference and
gives the verdict (:mod:`hil.bench.analysis`); the one runner for every topology
(:mod:`hil.bench.runner`, with the short entry points of :mod:`hil.bench.harness`); and the
report (:mod:`hil.bench.report`).  It builds on :mod:`hil.wire`.
"""
