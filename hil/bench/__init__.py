"""The HIL bench on a CAN bus: the plant node (:mod:`hil.bench.plant_node`), the board node
(:mod:`hil.bench.board_node`), the host that drives a run and checks every command against
the integer shadow and the float reference (:mod:`hil.bench.harness`), and the report
(:mod:`hil.bench.report`).  It builds on :mod:`hil.wire`.
"""
