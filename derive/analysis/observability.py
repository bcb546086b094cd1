"""Which states the sensors see at hover: the unobservable subspace of the hover linearization.

The seed paper's Table 1 says how each state is observed: attitude and position by stereo vision,
rates by the gyroscope, accelerations by the accelerometer, rotor speeds from voltage, current or an
optical sensor. :func:`observability` answers the same question for a model with sensor outputs
(the options ``imu``, ``mocap``, ``rpm``: :data:`SENSOR_GROUPS`) and a choice of groups: the model is
linearized at its hover (:func:`derive.analysis.trim.hover_point`) in the reduced error coordinates
(:func:`derive.analysis.linear.error_state`: a quaternion's attitude as the rotation vector
``rot_x, rot_y, rot_z``), ``dz' = A dz``, ``dy = C dz``, and the unobservable subspace is the largest
A-invariant subspace inside the null space of C (what no history of the chosen outputs tells from
hover). It is computed by shrinking ``null(C)`` to the vectors that A keeps in it, with orthonormal
bases (SVD), not from the powers of A in the observability matrix, whose entries span 30 orders of
magnitude for a motor time constant of 12.5 ms.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from derive.analysis.linear import error_state, linearize
from derive.analysis.trim import hover_point
from derive.model import Model
from derive.wording import did_you_mean, shown

__all__ = ["SENSOR_GROUPS", "Observability", "observability"]

#: The sensor groups, by the prefixes of the outputs each measures (derive.options): the IMU's
#: gyroscope and accelerometer, a position fix (the motion capture's position alone), the motion
#: capture's position and attitude (the paper's stereo vision), the rotor speeds.
SENSOR_GROUPS: dict[str, tuple[str, ...]] = {
    "imu": ("gyro_", "accel_"),
    "position": ("mocap_X", "mocap_Y", "mocap_Z"),
    "mocap": ("mocap_",),
    "rpm": ("Omega",),
}

#: Relative size below which a singular value counts as zero.
_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class Observability:
    """The unobservable subspace of one model and choice of sensor groups at hover.

    Attributes
    ----------
    model : the model's name.
    groups : the sensor groups chosen; ``outputs`` the output names they measure.
    names : the reduced coordinates (``derive.analysis.error_state``).
    basis : (n, k), an orthonormal basis of the unobservable subspace (k = 0: everything observable).
    """

    model: str
    groups: tuple[str, ...]
    outputs: tuple[str, ...]
    names: tuple[str, ...]
    basis: np.ndarray

    @property
    def rank(self) -> int:
        """The rank of the observability matrix: the coordinates less the unobservable dimensions."""
        return len(self.names) - self.basis.shape[1]

    def share(self) -> dict[str, float]:
        """Each coordinate's share in the unobservable subspace: 1 for a coordinate no output history
        sees, 0 for one it determines, between for a coordinate seen only in a combination."""
        return {n: float(v) for n, v in zip(self.names, np.sum(self.basis**2, axis=1), strict=True)}

    @property
    def unobservable(self) -> tuple[str, ...]:
        """The coordinates at least half in the unobservable subspace, in state order."""
        return tuple(n for n, v in self.share().items() if v > 0.5)


def _null(matrix: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the null space of ``matrix``, each row divided by its ``scale`` first
    (the rows are in different units: rad/s, m/s^2, m), so that a singular value below
    :data:`_TOLERANCE` is rounding, whatever the units."""
    used = scale > 0
    rows = matrix[used] / scale[used, None]
    if rows.shape[0] == 0:
        return np.eye(matrix.shape[1])
    _, singular, vt = np.linalg.svd(rows)
    rank = int(np.sum(singular > _TOLERANCE))
    return vt[rank:].T


def _outputs(model: Model, groups: Sequence[str]) -> tuple[str, ...]:
    chosen = []
    for group in groups:
        if group not in SENSOR_GROUPS:
            raise ValueError(
                f"unknown sensor group {shown(group)}{did_you_mean(group, SENSOR_GROUPS)}; the groups are "
                f"{', '.join(SENSOR_GROUPS)}"
            )
        names = [n for n in model.output_names if n.startswith(SENSOR_GROUPS[group])]
        if not names:
            raise ValueError(
                f"{model.name} has no outputs of the sensor group {group!r}; its outputs are "
                f"{', '.join(model.output_names) or 'none'} (the options imu, mocap, rpm add them)"
            )
        chosen += [n for n in names if n not in chosen]
    return tuple(n for n in model.output_names if n in chosen)


def observability(model: Model, p: Sequence[float], groups: Sequence[str]) -> Observability:
    """The unobservable subspace at hover of ``model`` with parameters ``p``, measured by ``groups``
    (names of :data:`SENSOR_GROUPS`).

    Raises
    ------
    ValueError
        For an unknown group, or one the model has no outputs of.
    """
    outputs = _outputs(model, groups)
    x0, u0 = hover_point(model, p)
    lin = linearize(model, x0, u0, p)
    reduced = error_state(model, x0)
    A = reduced.T @ lin.A @ reduced.E
    rows = [model.output_names.index(n) for n in outputs]
    C = lin.C[rows] @ reduced.E
    basis = _null(C, np.linalg.norm(C, axis=1))
    row_scale = np.linalg.norm(A, axis=1)  # each row of A P on the scale of A's row
    while basis.shape[1]:
        # the vectors of span(basis) that A maps into span(basis): (I - V V^T) A V w = 0
        leaving = A @ basis - basis @ (basis.T @ A @ basis)
        kept = _null(leaving, row_scale)
        if kept.shape[1] == basis.shape[1]:
            break
        basis, _ = np.linalg.qr(basis @ kept)
    return Observability(model.name, tuple(groups), outputs, reduced.names, basis)
