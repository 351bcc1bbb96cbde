"""soft-tube-gym: a pressurised hyperelastic tube, its material-safety shield, and RL on it."""

from soft_tube_gym.physics import (
    Gent,
    MooneyRivlin,
    NeoHookean,
    StrainEnergy,
    TubeGeometry,
    TubeParams,
)

__version__ = "0.1.0"

__all__ = [
    "Gent",
    "MooneyRivlin",
    "NeoHookean",
    "StrainEnergy",
    "TubeGeometry",
    "TubeParams",
    "__version__",
]
