"""robomat: firmware-in-the-loop toolkit for shape-changing robotic materials.

The float reference (:mod:`robomat.reference.kinematics`, :mod:`robomat.reference.ik`) is
the yardstick; the fixed-point C firmware (:mod:`robomat.firmware`) is held against it.
"""

__version__ = "0.1.0"
