"""Parameters of the pressurised tube: geometry, density, damping and the packed kernel vector.

Every default states its source:

* **paper**: Pagliocca, Koohbor, Trkov, "Encoding Material Safety using Control Barrier
  Functions for Soft Actuator Control" (arXiv 2509.23623), section "Kinematic and Dynamics
  Model".
* **datasheet**: Smooth-On Ecoflex 00-50 technical bulletin (specific gravity 1.07).
* **calibration**: the paper does not state the shear modulus ``mu`` or the damping ``eta``;
  they are fitted by ``python -m shields.calibrate`` to the features the paper reports for its
  shielded run (see :mod:`shields.calibrate` and ``docs/model.md`` section 11). The residual of each
  feature at the fitted values is recorded in :data:`CALIBRATION_RESIDUALS`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from soft_tube_gym.physics.damage import MullinsDamage
from soft_tube_gym.physics.materials import N_COEFFICIENTS, NeoHookean, StrainEnergy
from soft_tube_gym.physics.validation import real

#: The calibration result, as data: written by ``python -m shields.calibrate --write``.
CALIBRATION_FILE = Path(__file__).with_name("calibration.json")


def load_calibration(path: Path = CALIBRATION_FILE) -> tuple[float, float, dict[str, float]]:
    """``(mu in Pa, eta in Pa*s, residuals)`` from a calibration file (JSON)."""
    try:
        data = json.loads(Path(path).read_text())
        return (
            float(data["mu_pa"]),
            float(data["eta_pa_s"]),
            {str(k): float(v) for k, v in data["residuals"].items()},
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"calibration file {str(path)!r} is missing or malformed: {e}") from None


# --- the calibration result (python -m shields.calibrate), see module docstring ---
#: Shear modulus of Ecoflex 00-50 in Pa (calibration.json). Source: calibration (not stated in
#: the paper). Linear viscous damping coefficient in Pa*s (calibration.json). Source:
#: calibration (not stated in the paper). Residual of each feature of the paper's run at the
#: calibrated values (dimensionless).
CALIBRATED_MU_PA, CALIBRATED_ETA_PA_S, CALIBRATION_RESIDUALS = load_calibration()


def _validate_positive_fields(obj: Any) -> None:
    for f in fields(obj):
        if f.metadata.get("positive", False):
            object.__setattr__(
                obj,
                f.name,
                real(f"{type(obj).__name__}.{f.name}", getattr(obj, f.name), "positive"),
            )


@dataclass(frozen=True)
class TubeGeometry:
    """Undeformed geometry of the tube, SI units (m).

    :param inner_radius_m: inner radius ``Ri`` in m (paper: 10.21 mm).
    :param outer_radius_m: outer radius ``Ro`` in m (paper: 14.43 mm).
    :param length_m: effective length ``Z`` in m, end caps removed (paper: 90 mm).
    """

    inner_radius_m: float = field(default=10.21e-3, metadata={"positive": True})
    outer_radius_m: float = field(default=14.43e-3, metadata={"positive": True})
    length_m: float = field(default=90.0e-3, metadata={"positive": True})

    def __post_init__(self) -> None:
        _validate_positive_fields(self)
        if self.outer_radius_m <= self.inner_radius_m:
            raise ValueError(
                "TubeGeometry.outer_radius_m must be > inner_radius_m, got "
                f"outer_radius_m={self.outer_radius_m!r} <= inner_radius_m={self.inner_radius_m!r}"
            )

    @property
    def wall_thickness_m(self) -> float:
        """Wall thickness ``t = Ro - Ri`` in m."""
        return self.outer_radius_m - self.inner_radius_m

    @property
    def mean_radius_m(self) -> float:
        """Mean radius ``Rm = (Ro + Ri) / 2`` in m."""
        return 0.5 * (self.outer_radius_m + self.inner_radius_m)

    def with_wall_factor(self, factor: float) -> TubeGeometry:
        """The same tube with its wall thickness scaled by ``factor`` (dimensionless, > 0):
        the inner radius and the length stay, the outer radius moves (a batch cast thicker or
        thinner in the same core)."""
        factor = real("factor", factor, "positive")
        if factor == 1.0:
            return self
        outer = self.inner_radius_m + factor * self.wall_thickness_m
        return TubeGeometry(self.inner_radius_m, outer, self.length_m)

    @property
    def projected_areas_m2(self) -> tuple[float, float]:
        """The paper's projected areas ``A = [Z t, 2 pi Rm t]`` in m^2 (force = A * stress)."""
        t = self.wall_thickness_m
        return (self.length_m * t, 2.0 * math.pi * self.mean_radius_m * t)


@dataclass(frozen=True)
class TubeParams:
    """Everything the tube's dynamics need.

    :param geometry: undeformed geometry (paper).
    :param material: strain-energy model; default Neo-Hookean with the calibrated ``mu`` (Pa).
    :param damping_pa_s: viscous coefficient ``eta`` in Pa*s (calibration).
    :param density_kg_m3: density ``rho`` in kg/m^3 (datasheet: specific gravity 1.07).
    :param damage: the material's stress softening after its first loading (the Mullins
        effect, :class:`~soft_tube_gym.physics.damage.MullinsDamage`), or ``None`` (default:
        the paper's purely elastic material). Its state, the largest virgin energy reached,
        is the packed vector's last entry (:meth:`packed`).
    """

    geometry: TubeGeometry = field(default_factory=TubeGeometry)
    material: StrainEnergy = field(default_factory=lambda: NeoHookean(mu_pa=CALIBRATED_MU_PA))
    damping_pa_s: float = field(default=CALIBRATED_ETA_PA_S, metadata={"positive": True})
    density_kg_m3: float = field(default=1070.0, metadata={"positive": True})
    damage: MullinsDamage | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.geometry, TubeGeometry):
            raise ValueError(f"TubeParams.geometry must be a TubeGeometry, got {self.geometry!r}")
        if not isinstance(self.material, StrainEnergy):
            raise ValueError(
                f"TubeParams.material must be a StrainEnergy model, got {self.material!r}"
            )
        if self.damage is not None:
            object.__setattr__(self, "damage", MullinsDamage.of(self.damage))
        _validate_positive_fields(self)

    @property
    def mass_diag_kg_m(self) -> tuple[float, float]:
        """Diagonal of the constant mass matrix in kg*m (stretch coordinates).

        ``M = diag(rho pi (Ro^4 - Ri^4) Z / (2 Ri), rho pi / 3 (Ro^2 - Ri^2) Z^2)``.
        """
        g = self.geometry
        ri, ro, z, rho = g.inner_radius_m, g.outer_radius_m, g.length_m, self.density_kg_m3
        return (
            rho * math.pi * (ro**4 - ri**4) * z / (2.0 * ri),
            rho * math.pi / 3.0 * (ro**2 - ri**2) * z**2,
        )

    def replace(self, **changes: Any) -> TubeParams:
        """Return a copy with some fields changed (validated again)."""
        import dataclasses

        return dataclasses.replace(self, **changes)

    def packed(self, w_max_j_m3: float = 0.0) -> np.ndarray:
        """The parameters as the flat float64 vector the compiled kernels read.

        Layout (see :data:`soft_tube_gym.physics.kernels.P_*` for the indices): material kind
        code, the material's coefficients zero-padded to
        :data:`~soft_tube_gym.physics.materials.N_COEFFICIENTS`, projected areas ``A_t, A_z``
        (m^2), mass diagonal ``m_t, m_z`` (kg*m), ``eta`` (Pa*s), ``Ri`` (m), ``Z`` (m),
        inverse masses ``1/m_t, 1/m_z`` (1/(kg*m)); then the damage's ``1/r``, ``m``
        (J/m^3) and ``beta`` (all 0 without damage) and its state ``W_max`` (J/m^3): the
        largest virgin energy reached so far, ``w_max_j_m3`` (0: a virgin tube), which the
        holds of :mod:`soft_tube_gym.physics.kernels` read and their callers advance.
        """
        w_max = real("w_max_j_m3", w_max_j_m3)
        if w_max < 0.0:
            raise ValueError(f"w_max_j_m3 must be >= 0 (J/m^3), got {w_max!r}")
        damage = (0.0, 0.0, 0.0) if self.damage is None else self.damage.packed()
        a_t, a_z = self.geometry.projected_areas_m2
        m_t, m_z = self.mass_diag_kg_m
        coefficients = self.material.coefficients
        pad = [0.0] * (N_COEFFICIENTS - len(coefficients))
        return np.array(
            [
                float(self.material.kind),
                *coefficients,
                *pad,
                a_t,
                a_z,
                m_t,
                m_z,
                self.damping_pa_s,
                self.geometry.inner_radius_m,
                self.geometry.length_m,
                1.0 / m_t,
                1.0 / m_z,
                *damage,
                w_max,
            ],
            dtype=np.float64,
        )
