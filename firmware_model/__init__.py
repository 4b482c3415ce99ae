"""The board: position controller and backlash compensation device (BCD).

- :mod:`firmware_model.design`: the design values (one section of the project's parameters).
- :mod:`firmware_model.reference`: the float reference (what the paper's Simulink model computes).
- the integer-only fixed-point model beside it (the porting reference for a C/MCU port).

Nothing in this package imports python-can, numpy or anything that does I/O
on the step path, and nothing here knows the plant's equations.
"""
