"""matedit: paint-driven Phong material editing.

This package is the bottom layer shared by every other one (errors, image I/O, the display transform,
metrics) and the top layer the user meets (``matedit.cli``). ``reference`` <- ``approx`` <- ``edit``
depend on its helper modules only; only ``cli`` imports them in turn.
"""
__version__ = "0.1.0"
