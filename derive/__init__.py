"""Quadcopter plant models derived symbolically from the seed paper's assumptions.

The data flow is one way: an airframe parameter file and model options go into
:mod:`derive.physics`, which builds a frozen :class:`derive.model.Model`; backends
(CasADi functions, C and Python printers) consume only that ``Model``.
"""

from derive.model import Model, Quantity
from derive.physics import MODEL_NAMES, build_model

__all__ = ["MODEL_NAMES", "Model", "Quantity", "build_model"]
