"""The physics of the drive: two amplifiers, two DC motors, two gears with backlash, the load, encoders.

- :mod:`virtual_plant.params`   nameplate data and calibration (``PlantParams``)
- :mod:`virtual_plant.model`    the equations (numba-compiled, batch friendly)
- :mod:`virtual_plant.plant`    ``Plant``: step one control period with held speed references
- :mod:`virtual_plant.encoders` quantisation to counts

Nothing here knows about frames, buses or the board's algorithm.
"""
