"""The tube's physics as plain functions on arrays (no Gymnasium here).

* :mod:`~soft_tube_gym.physics.params`: frozen, validated parameter dataclasses.
* :mod:`~soft_tube_gym.physics.materials`: strain-energy models (Neo-Hookean, Mooney-Rivlin,
  Gent, Ogden) with gradient and Hessian.
* :mod:`~soft_tube_gym.physics.dynamics`: the NumPy reference dynamics and RK4.
* :mod:`~soft_tube_gym.physics.kernels`: compiled kernels for hot loops.
"""

from soft_tube_gym.physics import kernels
from soft_tube_gym.physics.damage import MullinsDamage
from soft_tube_gym.physics.dynamics import (
    damping_force,
    drift,
    elastic_force,
    input_vector,
    mass_matrix,
    pressure_force,
    radial_stretch,
    rk4_step,
    state_derivative,
)
from soft_tube_gym.physics.materials import (
    MATERIALS,
    Gent,
    MooneyRivlin,
    NeoHookean,
    Ogden,
    StrainEnergy,
    invariants,
)
from soft_tube_gym.physics.params import TubeGeometry, TubeParams

__all__ = [
    "MATERIALS",
    "MullinsDamage",
    "Gent",
    "MooneyRivlin",
    "NeoHookean",
    "Ogden",
    "StrainEnergy",
    "TubeGeometry",
    "TubeParams",
    "damping_force",
    "drift",
    "elastic_force",
    "input_vector",
    "invariants",
    "kernels",
    "mass_matrix",
    "pressure_force",
    "radial_stretch",
    "rk4_step",
    "state_derivative",
]
