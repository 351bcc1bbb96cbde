"""The HOCBF-QP material-safety shield (docs/model.md sections 5-9).

* :mod:`~shields.barriers`: barrier definitions (material safety, maximum stretch).
* :mod:`~shields.qp`: the safety QP, closed form and OSQP.
* :mod:`~shields.shield`: :class:`HOCBFShield`, the filter on the tube's physics.
* ``python -m shields.paper``: the paper's scenario; ``python -m shields.calibrate``: the fit of
  ``mu`` and ``eta``.
"""

from shields.barriers import Barrier, MaterialBarrier, MaxStretchBarrier
from shields.qp import FAILURE, OSQPProjector, Projection, Status, project_closed_form
from shields.shield import BarrierState, HOCBFShield, ShieldedRun
from shields.wrapper import MaterialSafetyShield, ShieldOptions, VectorMaterialSafetyShield

__all__ = [
    "FAILURE",
    "Barrier",
    "BarrierState",
    "HOCBFShield",
    "MaterialBarrier",
    "MaterialSafetyShield",
    "MaxStretchBarrier",
    "OSQPProjector",
    "Projection",
    "ShieldOptions",
    "ShieldedRun",
    "Status",
    "VectorMaterialSafetyShield",
    "project_closed_form",
]
