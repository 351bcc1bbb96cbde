"""soft-tube-gym: a pressurised hyperelastic tube, its material-safety shield, and RL on it.

Importing the package registers ``soft_tube_gym/SoftTube-v0`` (the bare tube),
``soft_tube_gym/SoftTubeShielded-v0`` (the tube inside the material-safety shield) and the
benchmark's task variants (:mod:`soft_tube_gym.tasks`) with Gymnasium;
``gym.make("soft_tube_gym:soft_tube_gym/SoftTube-v0")`` works without the import.
"""

from gymnasium.envs.registration import register, registry

from soft_tube_gym.physics import (
    Gent,
    MooneyRivlin,
    NeoHookean,
    StrainEnergy,
    TubeGeometry,
    TubeParams,
)

__version__ = "0.1.0"

ENV_ID = "soft_tube_gym/SoftTube-v0"
#: The same tube inside the material-safety shield (``shields.MaterialSafetyShield``), with
#: default settings; keywords reach the environment and the shield.
SHIELDED_ENV_ID = "soft_tube_gym/SoftTubeShielded-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="soft_tube_gym.envs.soft_tube:make_soft_tube",
        vector_entry_point="soft_tube_gym.envs.vector:SoftTubeVectorEnv",
        # Gymnasium's passive checker keeps the first reset's data for its first step and
        # crashes on that step (TypeError) when the first reset was refused, even after a good
        # reset; the tests run gymnasium.utils.env_checker.check_env on both ids instead
        disable_env_checker=True,
        # no max_episode_steps: the horizon is the environment's own episode_s, which it
        # truncates itself, so that its termination penalty and its truncation agree
    )
# the benchmark's task variants (soft_tube_gym.tasks): SoftTube-v0 with preset keywords
from soft_tube_gym.tasks import TASKS  # noqa: E402

for _task in TASKS.values():
    if _task.id not in registry:
        register(
            id=_task.id,
            entry_point="soft_tube_gym.envs.soft_tube:make_soft_tube",
            vector_entry_point="soft_tube_gym.envs.vector:SoftTubeVectorEnv",
            kwargs=dict(_task.kwargs),
            disable_env_checker=True,  # see SoftTube-v0's
        )
if SHIELDED_ENV_ID not in registry:
    # entry points given by name: importing soft_tube_gym does not import the shield layer
    register(
        id=SHIELDED_ENV_ID,
        entry_point="shields.wrapper:make_shielded",
        vector_entry_point="shields.wrapper:make_shielded_vector",
        disable_env_checker=True,  # see SoftTube-v0's
    )

__all__ = [
    "ENV_ID",
    "SHIELDED_ENV_ID",
    "Gent",
    "MooneyRivlin",
    "NeoHookean",
    "StrainEnergy",
    "TubeGeometry",
    "TASKS",
    "TubeParams",
    "__version__",
]
