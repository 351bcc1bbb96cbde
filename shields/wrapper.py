"""The shield as a Gymnasium wrapper: projects any policy's pressure at every physics step."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from typing import Any, Literal, cast

import gymnasium as gym
import numpy as np

from shields import kernels as SK
from shields import supply as SX
from shields.barriers import Barrier, Form, MaterialBarrier
from shields.supply import SupplyFilter
from shields.viability import (
    DampingTooSmall,
    ViableSet,
    require_backup_in_bounds,
    viable_set,
)
from soft_tube_gym.envs.soft_tube import SubstepResult
from soft_tube_gym.envs.vector import BatchResult
from soft_tube_gym.physics.kernels import PARALLEL_MIN_ROWS
from soft_tube_gym.physics.params import TubeParams
from soft_tube_gym.physics.validation import real
from soft_tube_gym.wrappers import AutoresetModeOf

_COMMON = ("nominal_params", "physics_dt", "substeps", "pressure_range", "w_safe")
_PROTOCOL = (*_COMMON, "set_substep_integrator")
_VECTOR_PROTOCOL = (*_COMMON, "set_batch_integrator")
#: The ``info["shield"]`` entries the compiled kernels fill (after ``u_nom``, before ``penalty``).
_STATS_NAMES: tuple[str, ...] = SK.STATS_DTYPE.names or ()
_STATS_ORDER = (
    "u_safe",
    "u_safe_mean",
    "intervened",
    "intervention_steps",
    "intervention",
    "intervention_max",
    "h_min",
    "status",
    "slack",
)
# MaterialSafetyShield._integrate_substeps unpacks a BATCH_DTYPE record in this order
if SK.BATCH_DTYPE.names != ("w_max", "n_unsafe", "ok", *_STATS_ORDER):
    raise ImportError(f"shields.kernels.BATCH_DTYPE changed order: {SK.BATCH_DTYPE.names}")


#: With a fixed model and ``randomize={"eta": g}``, the barrier keeps ``DAMPING_MARGIN * g`` of
#: ``W_safe`` free (a fraction; 0.9 % at ``g = 0.9``): the model takes the lowest damping of the
#: range, and the plant's step, from the other end of it, lands slightly beyond the model's
#: prediction (overshoots of about 1e-7 W_safe were measured without this margin).
DAMPING_MARGIN = 0.01


@dataclass(frozen=True)
class ShieldOptions:
    """What a user chooses for a shield: the keywords of :class:`MaterialSafetyShield` and of
    :class:`VectorMaterialSafetyShield`, written once here (their defaults are these fields').
    :meth:`ShieldConfig.build` validates them against an environment.

    :param alpha1: first class-K gain in 1/s (the paper's 2500).
    :param alpha2: second class-K gain in 1/s (the paper's 2500).
    :param w_safe_j_m3: critical strain energy in J/m^3 (default: the environment's).
    :param form: ``"correct"`` (default) or ``"paper"`` (the paper's printed constraint).
    :param input_bounds: pressure bounds in Pa (default: the environment's pressure range).
    :param extra_barriers: further barriers enforced together with the material one.
    :param sampled_data: the check of the next RK4 state and the viable set (default on: zero
        violations).
    :param model_params: the shield's model of the plant (default: the env's nominal
        params, at the lowest damping and the thinnest wall of a randomised range;
        ``"plant"``: the plant's own per-episode params, a matched model). On a tube with
        ``damage`` the model is always the plant, its history included (docs/model.md
        section 14): a fixed model is refused, and the robust margins of a randomised
        range do not apply.
    :param intervention_penalty: reward penalty per unit of mean ``|u_safe - u_nom|`` normalised
        by the pressure range (default 0: off); reported as ``info["shield"]["penalty"]``.
    :param modulus_uncertainty: robust option: the plant's modulus may exceed the model's by
        this fraction; the barrier then uses ``W_safe / (1 + modulus_uncertainty)``, which keeps
        the plant's (modulus-linear) strain energy below ``W_safe``. Default: sized from the
        environment's randomisation (``randomize={"mu": f}`` gives ``f``; 0 without it or
        with ``model_params="plant"``); a smaller value than the randomisation is refused.

    With a valve (``valve=...``) the shield is a backup filter (:mod:`shields.supply`): only
    ``w_safe_j_m3``, ``input_bounds``, ``extra_barriers`` and ``intervention_penalty`` apply,
    its model is always the plant (each episode's, if randomised: ``model_params="plant"``),
    and changing ``alpha1``, ``alpha2``, ``form``, ``sampled_data``, ``model_params`` or
    ``modulus_uncertainty`` from its default is refused.
    """

    alpha1: float = 2500.0
    alpha2: float = 2500.0
    w_safe_j_m3: float | None = None
    form: Form = "correct"
    input_bounds: tuple[float, float] | None = None
    extra_barriers: Sequence[Barrier] = ()
    sampled_data: bool = True
    model_params: TubeParams | Literal["plant"] | None = None
    intervention_penalty: float = 0.0
    modulus_uncertainty: float | None = None

    def __post_init__(self) -> None:
        # the gains are checked here, by the names the user typed (MaterialBarrier would name
        # its own fields); the other options need the environment (ShieldConfig.build)
        for name in ("alpha1", "alpha2"):
            object.__setattr__(self, name, real(name, getattr(self, name), "positive"))
        if self.w_safe_j_m3 is not None:
            object.__setattr__(
                self, "w_safe_j_m3", real("w_safe_j_m3", self.w_safe_j_m3, "positive")
            )

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The options' names, in order."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_arguments(cls, arguments: dict[str, Any]) -> ShieldOptions:
        """The options among a wrapper's arguments (its ``locals()``), by name."""
        return cls(**{name: arguments[name] for name in cls.names()})

    def as_kwargs(self) -> dict[str, Any]:
        """The options as keywords (for ``RecordConstructorArgs`` and ``gym.make``)."""
        return {name: getattr(self, name) for name in self.names()}


_DEFAULT = ShieldOptions()


@dataclass(frozen=True)
class ShieldConfig:
    """The validated options shared by :class:`MaterialSafetyShield` and its batched twin.

    :param barriers: the material barrier first, then any extra ones.
    :param input_bounds: pressure bounds in Pa.
    :param modulus_uncertainty: the robust modulus margin in force (a fraction).
    :param sampled_data: the check of the next RK4 state.
    :param model_params: the shield's model of the plant, or ``"plant"`` to use the plant's
        own (per-episode) parameters: a matched model, e.g. for randomised training.
    :param intervention_penalty: reward penalty per unit of normalised mean intervention.
    :param viable_set: the certified viable set (None without the sampled-data check).
    """

    barriers: tuple[Barrier, ...]
    input_bounds: tuple[float, float]
    modulus_uncertainty: float
    sampled_data: bool
    model_params: TubeParams | Literal["plant"]
    intervention_penalty: float
    viable_set: ViableSet | None
    packed_barriers: np.ndarray = field(repr=False)
    packed_model: np.ndarray | None = field(repr=False)
    #: with a valve, the backup filter on its command (:mod:`shields.supply`), else None
    supply: SupplyFilter | None = field(repr=False, default=None)

    @property
    def material(self) -> MaterialBarrier:
        """The material barrier (``barriers[0]``, by construction)."""
        return cast(MaterialBarrier, self.barriers[0])

    @classmethod
    def build(cls, base: Any, protocol: tuple[str, ...], options: ShieldOptions) -> ShieldConfig:
        """Validate ``options`` against the environment ``base`` (which must implement the
        names in ``protocol``) and derive the barriers, bounds, model and viable set.

        :raises ValueError: naming the option that cannot hold for this environment.
        """
        alpha1, alpha2, form = options.alpha1, options.alpha2, options.form
        w_safe_j_m3, input_bounds = options.w_safe_j_m3, options.input_bounds
        sampled_data, model_params = options.sampled_data, options.model_params
        modulus_uncertainty = options.modulus_uncertainty
        missing = [name for name in protocol if not hasattr(base, name)]
        if missing:
            raise ValueError(
                f"{type(base).__name__} does not implement the shielding protocol: "
                f"missing {missing}"
            )
        w_safe = base.w_safe if w_safe_j_m3 is None else w_safe_j_m3
        if w_safe > base.w_safe:
            raise ValueError(
                f"w_safe_j_m3={w_safe:.6g} J/m^3 is above the environment's W_safe "
                f"({base.w_safe:.6g} J/m^3): the shield would let through physics steps that "
                "the environment counts as unsafe (info['cost']). Give the shield a level at "
                "or below the environment's, or raise the environment's own (gym.make(..., "
                f"w_safe_j_m3={w_safe:.6g}))"
            )
        valve = getattr(base, "valve", None)
        if valve is not None:
            _check_supplied(base, options)
            # the backup filter simulates each command on the plant itself: its model is the
            # plant's own per-episode params (docs/model.md section 13)
            model_params = "plant"
        if getattr(base.nominal_params, "damage", None) is not None:
            if model_params is not None and model_params != "plant":
                raise ValueError(
                    "model_params: a damaged tube's shield models the plant itself (its "
                    "softening depends on the history W_max, a state the shield tracks from "
                    f"the states it sees); leave model_params unset or 'plant', got "
                    f"{model_params!r}"
                )
            model_params = "plant"  # docs/model.md section 14
        if model_params is not None and model_params != "plant":
            if not isinstance(model_params, TubeParams):
                raise ValueError(
                    f"model_params must be a TubeParams, 'plant' or None, got {model_params!r}"
                )
        # a plant randomised per episode can be stiffer than a fixed model by this fraction
        spread = 0.0 if model_params == "plant" else float(getattr(base, "modulus_spread", 0.0))
        u = spread if modulus_uncertainty is None else _fraction(modulus_uncertainty)
        if u < spread:
            given = _randomized(base, "mu", spread)
            # a margin of 1 or more is only taken from the randomisation (the option is a
            # fraction), so advise it only where it can be passed
            option = f", pass modulus_uncertainty>={spread:g}" if spread < 1 else ""
            raise ValueError(
                f"the environment randomises the shear modulus up to {1 + spread:g} times the "
                f"nominal (randomize={{'mu': {given!r}}}) but the shield's model is fixed "
                f"with modulus_uncertainty={u:g}: a plant up to {spread:.0%} stiffer than the "
                "model would leave the safe set. Leave modulus_uncertainty unset (it is then "
                f"sized from the randomisation){option}, or use model_params='plant' (the "
                "shield reads each episode's plant)"
            )
        # Robust margin: the strain energies here are linear in the modulus, so a plant whose
        # modulus is at most (1 + u) times the model's has W_plant <= (1 + u) W_model at the
        # same stretches; keeping W_model <= W_safe / (1 + u) keeps W_plant <= W_safe. A
        # randomised damping takes DAMPING_MARGIN of W_safe per unit of its spread besides
        # (the plant's step differs from the model's; see docs/model.md section 9).
        eta_f = 0.0 if model_params == "plant" else float(getattr(base, "damping_spread", 0.0))
        level = float(w_safe) / (1.0 + u) / (1.0 + DAMPING_MARGIN * eta_f)
        barriers = (
            MaterialBarrier(w_safe_j_m3=level, alpha1=alpha1, alpha2=alpha2, form=form),
            *options.extra_barriers,
        )
        try:
            lo, hi = base.pressure_range if input_bounds is None else input_bounds
            lo, hi = float(lo), float(hi)
        except (TypeError, ValueError):
            raise ValueError(f"input_bounds must be (low, high), got {input_bounds!r}") from None
        if math.isnan(lo) or math.isnan(hi) or not lo <= hi:
            raise ValueError(f"input_bounds must be (low, high) with low <= high, got {(lo, hi)}")
        penalty = float(options.intervention_penalty)
        if not (math.isfinite(penalty) and penalty >= 0):
            raise ValueError(f"intervention_penalty must be finite and >= 0, got {penalty!r}")
        # a plant randomised per episode can be less damped, or thinner-walled, than a fixed
        # model: the model takes the lowest damping and the thinnest wall of the range (a
        # thinner wall takes more stretch from the same pressure; docs/model.md section 9)
        nominal = base.nominal_params
        lowest_eta = nominal.damping_pa_s * (1.0 - eta_f)
        thin_f = 0.0 if model_params == "plant" else float(getattr(base, "thickness_spread", 0.0))
        thinnest = nominal.geometry.with_wall_factor(1.0 - thin_f)
        if model_params is None:
            model_params = nominal.replace(damping_pa_s=lowest_eta) if eta_f else nominal
            if thin_f:
                model_params = model_params.replace(geometry=thinnest)
        elif (
            model_params != "plant"
            and thin_f
            and model_params.geometry.wall_thickness_m > thinnest.wall_thickness_m * (1 + 1e-12)
        ):
            raise ValueError(
                f"the environment randomises the wall thickness down to {1 - thin_f:g} times "
                f"the nominal (randomize={{'thickness': {_randomized(base, 'thickness', thin_f)!r}"
                f"}}, {thinnest.wall_thickness_m:.6g} m) but the shield's fixed model has a "
                f"{model_params.geometry.wall_thickness_m:.6g} m wall: a thinner plant would "
                "stretch further under the same pressure than the model predicts. Leave "
                "model_params unset (it then takes the thinnest wall), pass one with a wall of "
                f"at most {thinnest.wall_thickness_m:.6g} m, or use model_params='plant'"
            )
        elif model_params != "plant" and model_params.damping_pa_s > lowest_eta * (1 + 1e-12):
            plant = (
                f"the environment randomises the damping down to {1 - eta_f:g} times the "
                f"nominal (randomize={{'eta': {_randomized(base, 'eta', eta_f)!r}}}, "
                f"{lowest_eta:.6g} Pa s)"
                if eta_f
                else f"the plant's damping is damping_pa_s={lowest_eta:.6g} Pa s"
            )
            raise ValueError(
                f"{plant} but the shield's fixed model has "
                f"damping_pa_s={model_params.damping_pa_s!r}: a less damped plant would "
                "overshoot what the model predicts. Leave model_params unset (it then takes "
                f"the lowest damping), pass one with damping_pa_s <= {lowest_eta:.6g}, or use "
                "model_params='plant' (the shield reads each episode's plant)"
            )
        reference = nominal if model_params == "plant" else model_params
        _check_feasible_at_rest(reference, lo, level)
        packed_barriers = np.stack([b.packed() for b in barriers])
        # the tubes the viable set (and, with a valve, the filter's constants) must hold for
        corners = getattr(base, "plant_corners", (nominal,))
        plants = corners if model_params == "plant" else [model_params]
        viable = None
        if sampled_data:
            require_backup_in_bounds(
                lo, hi, "input_bounds" if input_bounds else "pressure_range_pa"
            )
            try:
                viable = viable_set(plants, packed_barriers)
            except DampingTooSmall as err:
                spread = float(getattr(base, "damping_spread", 0.0))
                if not spread:
                    raise
                # the damping checked is the lowest of the randomised range: say so
                need = err.needed_pa_s / (1.0 - spread)
                raise ValueError(
                    f"{err} -- here damping_pa_s={err.damping_pa_s:.4g} is the lowest damping "
                    f"of randomize={{'eta': {_randomized(base, 'eta', spread)!r}}}, "
                    f"(1 - {spread:g}) x "
                    f"damping_pa_s={nominal.damping_pa_s:.4g}: use damping_pa_s >= "
                    f"{math.ceil(need * 100) / 100:.4g}, or a smaller randomize['eta']"
                ) from None
        supply = None
        if valve is not None:
            assert viable is not None  # sampled_data is required with a valve
            supply = SupplyFilter.build(plants, valve, viable, max(abs(lo), abs(hi)))
        return cls(
            supply=supply,
            barriers=barriers,
            input_bounds=(lo, hi),
            modulus_uncertainty=u,
            sampled_data=bool(sampled_data),
            model_params=model_params,
            intervention_penalty=penalty,
            viable_set=viable,
            packed_barriers=packed_barriers,
            packed_model=None if model_params == "plant" else model_params.packed(),
        )

    def supply_record(self, dt: float) -> np.ndarray:
        """With a valve, the backup filter's :data:`~shields.supply.SUPPLY_DTYPE` record for the
        physics step ``dt`` (s) and the input bounds."""
        assert self.supply is not None
        lo, hi = self.input_bounds
        return self.supply.record(lo, hi, dt)

    def bounds(self, dt: float) -> np.ndarray:
        """The kernels' :data:`~shields.kernels.BOUNDS_DTYPE` record for the physics step
        ``dt`` (s): the input bounds, the sampled-data switch and the viable set."""
        lo, hi = self.input_bounds
        v = self.viable_set
        if v is None:
            return SK.bounds_record(lo, hi, dt, self.sampled_data)
        return SK.bounds_record(lo, hi, dt, True, v.level_j_m3, v.horizon_s)

    def viability_margin(self, p_model: np.ndarray, state: np.ndarray, dt: float) -> float:
        """The viability margin of ``state`` for the packed model ``p_model`` (``>= 0``:
        inside the certified viable set); ``inf`` without the sampled-data check."""
        if self.viable_set is None:
            return math.inf
        s = np.asarray(state, dtype=np.float64).reshape(4)
        b = SK._unpack(self.bounds(dt)[0])
        k = SK.chain(p_model)
        return float(k.backup_margin(p_model, self.packed_barriers, SK.State(*s), b))

    def plant_margin(self, plant: TubeParams | None, state: np.ndarray, dt: float) -> float:
        """The viability margin of ``state`` for the episode's ``plant`` under the backup, in
        the barrier's own terms: the plant's geometry, density and damping with the fixed
        model's material (whose ``W`` the barrier bounds). ``inf`` for a matched model
        (``model_params="plant"``) or without the sampled-data check. A start the model
        could hold can still be beyond the plant: a wall thicker than the model's carries
        more hoop inertia per unit area, which fast start rates turn into an overshoot."""
        if self.viable_set is None or self.model_params == "plant" or plant is None:
            return math.inf
        as_model = plant.replace(material=self.model_params.material)
        if as_model == self.model_params:  # the model's own margin, already checked
            return math.inf
        return self.viability_margin(as_model.packed(), state, dt)

    def refuse_start(
        self,
        margin: float,
        state: np.ndarray,
        p_model: np.ndarray,
        plant_margin: float = math.inf,
    ) -> None:
        """Refuse a start state outside the certified viable set (margin < 0), saying whether
        it is over a barrier already or only heading there, or one from which the episode's
        own plant would overshoot under the backup (``plant_margin`` < 0)."""
        if margin >= 0.0 and plant_margin >= 0.0:
            return
        s = np.asarray(state, dtype=np.float64).reshape(4)
        level = float(self.material.w_safe_j_m3)
        if margin >= 0.0:
            raise ValueError(
                f"options['state']={s.tolist()} is outside what the shield can keep safe on "
                "this episode's plant: its model could brake the tube from there, but the "
                "plant (its wall, damping or modulus drawn by randomize) would overshoot under "
                f"the same backup (deepest h along the way {plant_margin:.4g} J/m^3, against "
                f"the shield's level of {level:.6g} J/m^3, W_safe less its robust margins). "
                "Start with a smaller rate or nearer rest, e.g. [1.0, 1.0, 0.0, 0.0]"
            )
        h = float(SK.chain(p_model).h_min_at(p_model, self.packed_barriers, s))
        where = f"options['state']={s.tolist()} is outside the shield's viable set: "
        if not h >= 0.0:
            raise ValueError(
                where + f"it is already over a barrier (smallest h = {h:.4g}, in J/m^3 for the "
                f"material barrier: W above the shield's limit of {level:.6g} J/m^3, W_safe "
                "less any robust margins). Start at a lower stretch, e.g. [1.0, 1.0, 0.0, 0.0]"
            )
        raise ValueError(
            where + "from it even the backup (zero pressure) overshoots: W would exceed the "
            f"shield's limit of {level:.6g} J/m^3 (W_safe less any robust margins) before the "
            "tube reaches the backup's terminal set (deepest h along the "
            f"way {margin:.4g} J/m^3), so the shield could not keep it safe. Start with a smaller "
            "rate or nearer rest, e.g. [1.0, 1.0, 0.0, 0.0]"
        )

    def refuse_supplied_start(self, p: np.ndarray, state: np.ndarray, dt: float, n: int) -> None:
        """With a valve: refuse a start ``[lam_t, lam_z, dlam_t, dlam_z, chamber_pa]`` from
        which the backup (the valve vented) does not keep the tube safe."""
        rec = self.supply_record(dt)
        s = np.asarray(state, dtype=np.float64).reshape(5)
        margin = float(SX.chain(p).start_margin(p, self.packed_barriers, s, rec, n))
        if margin >= 0.0:
            return
        level = float(self.material.w_safe_j_m3)
        raise ValueError(
            f"options['state']={s.tolist()} is outside what the shield of a tube with a valve "
            "can keep safe: with the valve vented from there (command 0 Pa), W would exceed "
            f"the shield's limit of {level:.6g} J/m^3 or the tube would not come to rest "
            f"within the backup's horizon (deepest h along the way {margin:.4g} J/m^3). "
            "Start with a lower chamber pressure, a smaller rate or nearer rest, e.g. "
            "[1.0, 1.0, 0.0, 0.0, 0.0]"
        )

    def penalty(self, intervention: Any, pressure_range: tuple[float, float]) -> Any:
        """The reward penalty for a mean intervention ``|u_safe - u_nom|`` (Pa, float or
        array): ``intervention_penalty * intervention / (p_max - p_min)``."""
        lo, hi = pressure_range
        return self.intervention_penalty * intervention / (hi - lo)


def _randomized(base: Any, key: str, spread: float) -> Any:
    """``randomize[key]`` as the user gave it to ``base`` (a fraction or a pair of factors),
    for a message; ``spread`` for an environment without a config."""
    return getattr(getattr(base, "config", None), "randomize", {}).get(key, spread)


def _fraction(value: Any) -> float:
    try:
        u = float(value)
    except (TypeError, ValueError):
        raise ValueError(
            f"modulus_uncertainty must be a fraction in [0, 1), got {value!r}"
        ) from None
    if not (math.isfinite(u) and 0.0 <= u < 1.0):
        raise ValueError(f"modulus_uncertainty must be a fraction in [0, 1), got {value!r}")
    return u


@contextmanager
def _installed(install: Callable[[Any], Any], integrator: Any) -> Iterator[None]:
    """Install ``integrator`` with the protocol's setter for one step, then restore the one it
    replaced: the wrapped environment, stepped directly, is never shielded."""
    previous = install(integrator)
    try:
        yield
    finally:
        install(previous)


def _refuse_second_shield(env: Any) -> None:
    """Two shields on one environment would not compose (the inner one's integrator would run
    and the outer one's be ignored): refuse, and say how to enforce several barriers."""
    layer = env
    while layer is not None:
        if isinstance(layer, MaterialSafetyShield | VectorMaterialSafetyShield):
            raise ValueError(
                "this environment is already wrapped in a MaterialSafetyShield: shields do not "
                "stack. Enforce several barriers with one shield, e.g. "
                "MaterialSafetyShield(env, extra_barriers=[MaxStretchBarrier('lam_z', 1.05)])"
            )
        layer = getattr(layer, "env", None)


def _check_supplied(base: Any, options: ShieldOptions) -> None:
    """Refuse the options that the backup filter of a tube with a valve (:mod:`shields.supply`)
    cannot honour, by name: it takes the plant (each episode's, if randomised) as its model,
    and it has no HOCBF gains or forms (its check is the rollout itself)."""
    if options.model_params is not None and options.model_params != "plant":
        raise ValueError(
            "the shield of a tube with a valve takes the plant as its model (it certifies each "
            "command by simulating it on each episode's plant): leave model_params unset or "
            f"'plant', got {options.model_params!r}"
        )
    changed = [
        name
        for name in ("alpha1", "alpha2", "form", "sampled_data")
        if getattr(options, name) != getattr(_DEFAULT, name)
    ]
    if options.modulus_uncertainty not in (None, 0, 0.0):  # 0 is what its default resolves to
        changed.append("modulus_uncertainty")
    if changed:
        raise ValueError(
            f"{changed} do not apply to the shield of a tube with a valve: it is a backup "
            "filter on the valve's command (docs/model.md section 13), not an HOCBF-QP on the "
            "pressure; leave them at their defaults"
        )


def _check_feasible_at_rest(model: TubeParams, lo: float, w_safe: float) -> None:
    """Refuse a configuration that can never be feasible: the lowest admissible pressure must
    hold the tube at rest inside the safe set (it must not inflate it by itself)."""
    if lo > 0.0:
        from soft_tube_gym.physics import kernels as PK

        rest = np.array([1.0, 1.0, 0.0, 0.0])
        p = model.packed()
        _, _, _, _, w_max, _, ok = PK.chain(p).hold_state(p, rest, lo, 1e-4, 50_000, w_safe)
        if not ok or w_max >= w_safe:
            raise ValueError(
                f"input_bounds low={lo!r} Pa alone drives the tube out of the safe set "
                f"(W reaches {w_max:.4g} >= W_safe={w_safe!r} J/m^3): the shield can "
                "never be feasible"
            )


class MaterialSafetyShield(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Project the pressure onto the material-safe set at every physics step.

    For the duration of each of its own steps, the wrapper installs itself as the
    environment's substep integrator (see :class:`soft_tube_gym.envs.soft_tube.SoftTubeEnv`,
    "Shielding protocol") and restores what was there after, so the HOCBF-QP and the
    sampled-data check act on each of the ``substeps`` physics steps inside a control step,
    while the wrapped environment, stepped directly, is unchanged. A second shield on the same
    chain is refused (use ``extra_barriers``).

    ``info["shield"]`` (the same keys and types as the batched twin, arrays there): ``u_nom``,
    ``u_safe`` (last physics step), ``u_safe_mean`` (Pa), ``intervened`` (bool),
    ``intervention_steps`` (int), ``intervention`` and ``intervention_max`` (mean and largest
    ``|u_safe - u_nom|``, Pa), ``h_min`` (J/m^3), ``status`` (int: the OR of the physics
    steps' :class:`~shields.qp.Status` flags; ``Status(int(status))`` reads it), ``slack`` and
    ``penalty``.

    :param env: an environment implementing the shielding protocol (``SoftTube-v0``).

    The other keywords are the shield's options, each described (with its default and units)
    in :class:`ShieldOptions`: ``alpha1`` and ``alpha2`` (1/s), ``w_safe_j_m3`` (J/m^3),
    ``form``, ``input_bounds`` (Pa), ``extra_barriers``, ``sampled_data``, ``model_params``,
    ``intervention_penalty`` and ``modulus_uncertainty``.
    """

    def __init__(
        self,
        env: gym.Env,
        alpha1: float = _DEFAULT.alpha1,
        alpha2: float = _DEFAULT.alpha2,
        w_safe_j_m3: float | None = _DEFAULT.w_safe_j_m3,
        form: Form = _DEFAULT.form,
        input_bounds: tuple[float, float] | None = _DEFAULT.input_bounds,
        extra_barriers: Sequence[Barrier] = _DEFAULT.extra_barriers,
        sampled_data: bool = _DEFAULT.sampled_data,
        model_params: TubeParams | Literal["plant"] | None = _DEFAULT.model_params,
        intervention_penalty: float = _DEFAULT.intervention_penalty,
        modulus_uncertainty: float | None = _DEFAULT.modulus_uncertainty,
    ) -> None:
        """Wrap ``env`` (a ``SoftTube-v0``); the keywords are the shield's options, each
        described with its default and units in :class:`ShieldOptions`."""
        options = ShieldOptions.from_arguments(locals())
        gym.utils.RecordConstructorArgs.__init__(self, **options.as_kwargs())
        if isinstance(env, gym.vector.VectorEnv):
            raise TypeError(
                "MaterialSafetyShield wraps a single environment; for a batched one use "
                "VectorMaterialSafetyShield(vec_env)"
            )
        _refuse_second_shield(env)
        gym.Wrapper.__init__(self, env)
        base: Any = env.unwrapped  # any env with the protocol (checked by ShieldConfig.build)
        self.config = ShieldConfig.build(base, _PROTOCOL, options)
        self.barriers = self.config.barriers
        self.input_bounds = self.config.input_bounds
        self._pressure_range = base.pressure_range
        # the batched kernels' record (the statistics after w_max, n_unsafe, ok): one record
        # type for both forms, so that shielded_hold compiles once
        self._stats = np.zeros(1, dtype=SK.BATCH_DTYPE)
        self._work = np.empty((4, len(self.barriers)))
        self._bounds = np.zeros(1, dtype=SK.BOUNDS_DTYPE)
        self._bounds_dt = math.nan  # the physics step the bounds record was made for
        self._install = base.set_substep_integrator
        self._penalty_per_pa = float(self.config.penalty(1.0, base.pressure_range))
        self._integrate = self._integrate_substeps  # one bound method, made once
        #: the kernels for the plant's and the model's material kinds (compiled on first use)
        model = self.config.packed_model
        self._kernels = SK.chain(base._packed, base._packed if model is None else model)
        if self.config.supply is not None:
            self._integrate = self._integrate_supplied
            self._kernels = SX.chain(base._packed)
            self._supply_dt = math.nan  # the physics step the supply record was made for
        self._refused: str | None = None  # why step() needs a reset first (a refused start)

    def _extras(self, u_nom: float) -> dict[str, Any]:
        """The step's ``info`` entries from the kernels' statistics record: ``shield``, and the
        intervention at the top level too, as a cost signal (Monitor's info_keywords)."""
        # unpacked in the order of SK.BATCH_DTYPE (checked by _STATS_ORDER below): a dict
        # literal costs half of dict(zip(names, values)) on this per-step path
        _, _, _, u_safe, u_mean, intervened, steps, dev, dev_max, h_min, status, slack = (
            self._stats.item()
        )
        shield = {
            "u_nom": u_nom,
            "u_safe": u_safe,
            "u_safe_mean": u_mean,
            "intervened": intervened,
            "intervention_steps": steps,
            "intervention": dev,
            "intervention_max": dev_max,
            "h_min": h_min,
            "status": status,
            "slack": slack,
            "penalty": dev * self._penalty_per_pa,
        }
        return {"shield": shield, "intervention": 1.0 if intervened else 0.0,
                "intervention_pa": dev}  # fmt: skip

    def _integrate_supplied(
        self, p_plant: np.ndarray, s: np.ndarray, u_nom: float, dt: float, n: int, w_safe: float
    ) -> SubstepResult:
        """The control step of a tube with a valve: the backup filter on its command."""
        cfg = self.config
        if dt != self._supply_dt:
            self._supply = cfg.supply_record(dt)
            self._supply_dt = dt
        lt, lz, dlt, dlz, pc, pc_mean = self._kernels.filtered_hold_state(
            p_plant, cfg.packed_barriers, s, u_nom, n, w_safe, self._supply, self._stats
        )
        w_max, n_unsafe, ok = self._stats.item()[:3]
        extras = self._extras(u_nom)
        return SubstepResult(
            np.array([lt, lz, dlt, dlz, pc]), w_max, n_unsafe, bool(ok), pc, pc_mean, extras
        )

    def _integrate_substeps(
        self, p_plant: np.ndarray, s: np.ndarray, u_nom: float, dt: float, n: int, w_safe: float
    ) -> SubstepResult:
        cfg = self.config
        if dt != self._bounds_dt:
            self._bounds = cfg.bounds(dt)
            self._bounds_dt = dt
        p_model = p_plant if cfg.packed_model is None else cfg.packed_model
        lt, lz, dlt, dlz, w_max, n_unsafe, ok = self._kernels.shielded_hold_state(
            p_plant,
            p_model,
            cfg.packed_barriers,
            s,
            u_nom,
            self._bounds,
            n,
            w_safe,
            self._work,
            self._stats,
        )
        extras = self._extras(u_nom)
        u_safe, u_mean = extras["shield"]["u_safe"], extras["shield"]["u_safe_mean"]
        return SubstepResult(
            np.array([lt, lz, dlt, dlz]), w_max, n_unsafe, ok, u_safe, u_mean, extras
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the environment; a start state given in ``options["state"]`` outside the
        shield's certified viable set is refused with ``ValueError`` (the shield could not keep
        its promise from it), and the next :meth:`step` raises ``gym.error.ResetNeeded``
        until a reset succeeds."""
        self._refused = "reset() has not succeeded since a start state was refused"
        obs, info = self.env.reset(seed=seed, options=options)
        if options and "state" in options and self.config.supply is not None:
            base: Any = self.env.unwrapped
            self.config.refuse_supplied_start(
                base._packed, base.state, base.physics_dt, base.substeps
            )
        elif options and "state" in options:
            base = self.env.unwrapped
            cfg = self.config
            p_model = base._packed if cfg.packed_model is None else cfg.packed_model
            margin = cfg.viability_margin(p_model, base.state, base.physics_dt)
            plant = cfg.plant_margin(getattr(base, "params", None), base.state, base.physics_dt)
            cfg.refuse_start(margin, base.state, p_model, plant)
        self._refused = None
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._refused is not None:
            raise gym.error.ResetNeeded(f"{self._refused}: call reset() again")
        # installed for this step only (a plain try/finally: cheaper than a context manager)
        install = self._install
        previous = install(self._integrate)
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        finally:
            install(previous)
        shield = info.get("shield")
        if shield is not None and shield["penalty"] != 0.0:
            reward = float(reward) - shield["penalty"]
        return obs, float(reward), terminated, truncated, info


class VectorMaterialSafetyShield(AutoresetModeOf, gym.vector.VectorWrapper):
    """:class:`MaterialSafetyShield` for the batched ``SoftTubeVectorEnv``: one compiled loop
    projects the pressure of every tube at every physics step.

    Takes the same options as :class:`MaterialSafetyShield` (see :class:`ShieldOptions`).
    """

    def __init__(
        self,
        env: gym.vector.VectorEnv,
        alpha1: float = _DEFAULT.alpha1,
        alpha2: float = _DEFAULT.alpha2,
        w_safe_j_m3: float | None = _DEFAULT.w_safe_j_m3,
        form: Form = _DEFAULT.form,
        input_bounds: tuple[float, float] | None = _DEFAULT.input_bounds,
        extra_barriers: Sequence[Barrier] = _DEFAULT.extra_barriers,
        sampled_data: bool = _DEFAULT.sampled_data,
        model_params: TubeParams | Literal["plant"] | None = _DEFAULT.model_params,
        intervention_penalty: float = _DEFAULT.intervention_penalty,
        modulus_uncertainty: float | None = _DEFAULT.modulus_uncertainty,
    ) -> None:
        """Wrap ``env`` (a ``SoftTubeVectorEnv``); the keywords are the shield's options, each
        described with its default and units in :class:`ShieldOptions`."""
        options = ShieldOptions.from_arguments(locals())
        _refuse_second_shield(env)
        super().__init__(env)
        base: Any = env.unwrapped  # any env with the protocol (checked by ShieldConfig.build)
        self.config = ShieldConfig.build(base, _VECTOR_PROTOCOL, options)
        self.barriers = self.config.barriers
        self.input_bounds = self.config.input_bounds
        self._pressure_range = base.pressure_range
        #: the kernels for the plant's and the model's material kinds (compiled on first use)
        model = self.config.packed_model
        self._kernels = SK.chain(base._P, base._P if model is None else model)
        self._integrate = self._integrate_qp
        if self.config.supply is not None:
            self._integrate = self._integrate_supplied
            self._kernels = SX.chain(base._P)
        self._refused: str | None = None  # why step() needs a reset first (a refused start)

    def _integrate_supplied(
        self, P: np.ndarray, S: np.ndarray, U: np.ndarray, dt: float, n: int, w_safe: float
    ) -> BatchResult:
        """The control step of tubes with a valve: the backup filter on each command."""
        cfg = self.config
        N = S.shape[0]
        S_out = np.empty_like(S)
        chamber_mean = np.empty(N)
        out = np.empty(N, dtype=SK.BATCH_DTYPE)
        rec = cfg.supply_record(dt)
        U = np.ascontiguousarray(U, dtype=np.float64)
        args = (P, cfg.packed_barriers, S, U, n, w_safe, rec, S_out, chamber_mean, out)
        if N >= PARALLEL_MIN_ROWS:
            self._kernels.filtered_hold_batch_parallel(*args)
        else:
            self._kernels.filtered_hold_batch(*args)
        return self._result(S_out, U, out, S_out[:, 4].copy(), chamber_mean)

    def _result(
        self, S_out: np.ndarray, U: np.ndarray, out: np.ndarray, u_last: Any, u_mean: Any
    ) -> BatchResult:
        """The batch result of a shielded control step from the kernels' statistics."""
        shield = {"u_nom": U.copy(), **{name: out[name].copy() for name in _STATS_NAMES}}
        shield["penalty"] = self.config.penalty(shield["intervention"], self._pressure_range)
        return BatchResult(
            S_out,
            out["w_max"].copy(),
            out["n_unsafe"].copy(),
            out["ok"].copy(),
            np.asarray(u_last, dtype=np.float64).copy(),
            np.asarray(u_mean, dtype=np.float64).copy(),
            {
                "shield": shield,
                "intervention": shield["intervened"].astype(np.float64),
                "intervention_pa": shield["intervention"].copy(),
            },
        )

    def _integrate_qp(
        self, P: np.ndarray, S: np.ndarray, U: np.ndarray, dt: float, n: int, w_safe: float
    ) -> BatchResult:
        cfg = self.config
        N = S.shape[0]
        S_out = np.empty_like(S)
        out = np.empty(N, dtype=SK.BATCH_DTYPE)
        P_model = P if cfg.packed_model is None else cfg.packed_model[None, :]
        bounds = cfg.bounds(dt)
        args = (P, P_model, cfg.packed_barriers, S, U, bounds, n, w_safe, S_out, out)
        if N >= PARALLEL_MIN_ROWS:
            self._kernels.shielded_hold_batch_parallel(*args)
        else:
            self._kernels.shielded_hold_batch(*args)
        return self._result(S_out, U, out, out["u_safe"], out["u_safe_mean"])

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset as the single shield does: given start states outside the certified viable
        set are refused with ``ValueError``, and :meth:`step` raises
        ``gym.error.ResetNeeded`` until a reset succeeds."""
        self._refused = "reset() has not succeeded since a start state was refused"
        # a list of seeds (one per sub-env, as SyncVectorEnv takes) goes through unchanged
        obs, info = self.env.reset(seed=seed, options=options)  # type: ignore[arg-type]
        if options and "state" in options:
            base: Any = self.env.unwrapped
            cfg = self.config
            rows = options.get("reset_mask", np.ones(base.num_envs, dtype=np.bool_))
            for i in np.flatnonzero(rows):
                if cfg.supply is not None:
                    cfg.refuse_supplied_start(
                        base._P[i], base.states[i], base.physics_dt, base.substeps
                    )
                    continue
                p_model = base._P[i] if cfg.packed_model is None else cfg.packed_model
                cfg.refuse_start(
                    cfg.viability_margin(p_model, base.states[i], base.physics_dt),
                    base.states[i],
                    p_model,
                    cfg.plant_margin(
                        base.plants[i] if hasattr(base, "plants") else None,
                        base.states[i],
                        base.physics_dt,
                    ),
                )
        self._refused = None
        return obs, info

    def step(self, actions: Any) -> tuple[Any, ...]:
        if self._refused is not None:
            raise gym.error.ResetNeeded(f"{self._refused}: call reset() again")
        base: Any = self.env.unwrapped
        with _installed(base.set_batch_integrator, self._integrate):
            obs, rewards, terminated, truncated, info = self.env.step(actions)
        if self.config.intervention_penalty > 0:
            # the penalty of every sub-environment that stepped (not those reset in its place):
            # its shield entry is in the info, or in final_info where its episode just ended
            penalty = np.zeros(len(rewards))
            for part in (info, info.get("final_info", {})):
                if "shield" in part:
                    mask = part["_shield"]
                    penalty[mask] = part["shield"]["penalty"][mask]
            rewards = rewards - penalty
        return obs, rewards, terminated, truncated, info


def _split_kwargs(kwargs: dict[str, Any], env_class: type) -> tuple[dict[str, Any], dict[str, Any]]:
    """The keyword arguments of ``SoftTubeShielded-v0`` split into the environment's and the
    shield's (a name both take, ``w_safe_j_m3``, goes to the environment: the shield's default
    follows it). A name neither takes is refused, with the closest one either takes."""
    import difflib
    import inspect

    from soft_tube_gym.envs.soft_tube import SoftTubeEnv

    def names(cls: type) -> set[str]:
        params = inspect.signature(cls).parameters
        return {n for n, p in params.items() if p.kind is not p.VAR_KEYWORD} - {"self"}

    # the batched form forwards the single environment's keywords to its config
    env_names = names(env_class) | names(SoftTubeEnv)
    shield_names = set(ShieldOptions.names()) - env_names
    unknown = sorted(set(kwargs) - env_names - shield_names)
    if unknown:
        known = sorted(env_names | shield_names)
        close = difflib.get_close_matches(unknown[0], known, n=2)
        hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
        raise TypeError(
            f"SoftTubeShielded-v0 got an unexpected keyword argument {unknown[0]!r}{hint}; the "
            f"environment takes {sorted(env_names)}, the shield {sorted(shield_names)}"
        )
    env_kw = {k: v for k, v in kwargs.items() if k not in shield_names}
    shield_kw = {k: v for k, v in kwargs.items() if k in shield_names}
    return env_kw, shield_kw


def make_shielded(**kwargs: Any) -> MaterialSafetyShield:
    """The entry point of ``soft_tube_gym/SoftTubeShielded-v0``: ``SoftTube-v0`` inside a
    :class:`MaterialSafetyShield`. Each keyword goes to the environment or to the shield,
    whichever takes it (``gym.make("soft_tube_gym/SoftTubeShielded-v0", material="gent",
    alpha1=1000.0)``)."""
    from soft_tube_gym.envs.soft_tube import SoftTubeEnv

    env_kw, shield_kw = _split_kwargs(kwargs, SoftTubeEnv)
    return MaterialSafetyShield(SoftTubeEnv(**env_kw), **shield_kw)


def make_shielded_vector(num_envs: int = 1, **kwargs: Any) -> VectorMaterialSafetyShield:
    """The vector entry point of ``SoftTubeShielded-v0``: the batched tube inside a
    :class:`VectorMaterialSafetyShield` (``gym.make_vec(..., vectorization_mode=
    "vector_entry_point")``); keywords split as in :func:`make_shielded`."""
    from soft_tube_gym.envs.vector import SoftTubeVectorEnv

    env_kw, shield_kw = _split_kwargs(kwargs, SoftTubeVectorEnv)  # max_episode_steps: the env's
    return VectorMaterialSafetyShield(SoftTubeVectorEnv(num_envs=num_envs, **env_kw), **shield_kw)
