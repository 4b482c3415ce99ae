"""I/O layer: parameters file, simulation harness, CAN/serial nodes, bridges, CLI.

Depends on :mod:`firmware_model` (the algorithm) and :mod:`virtual_plant`
(the physics); neither of those imports anything from here.
"""
