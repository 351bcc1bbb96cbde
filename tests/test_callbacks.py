"""agents.training.callbacks.SafetyEvalCallback: SB3's evaluation with its safety logged."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import soft_tube_gym
from agents.training.callbacks import SafetyEvalCallback
from shields import MaterialSafetyShield

EPISODE_S = 0.2  # 20 control steps


def _make(shielded: bool):
    def make() -> gym.Env:
        env = gym.make(soft_tube_gym.ENV_ID, episode_s=EPISODE_S)
        return Monitor(MaterialSafetyShield(env) if shielded else env)

    return make


def _frozen_full_pressure_ppo(env) -> PPO:
    """A PPO whose deterministic action is the maximum pressure (the action net's bias far
    above 1, clipped) and whose learning rate is 0, so that every evaluation is of the same
    policy: the unshielded tube bursts, the shielded one is held."""
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, learning_rate=0.0,
                seed=0, verbose=0)  # fmt: skip
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.fill_(5.0)
    return model


def _by_hand(shielded: bool, seed: int, evaluations: int, model: PPO) -> list[dict]:
    """What the tags should be: evaluate_policy on a like-seeded env, the infos summed here."""
    env = DummyVecEnv([_make(shielded)])
    env.seed(seed)
    out = []
    for _ in range(evaluations):
        ep = {"cost": [], "unsafe": [], "rate": []}
        acc = {"cost": 0.0, "unsafe": 0, "interv": 0.0, "n": 0}

        def each_step(locals_, _globals, ep=ep, acc=acc):
            info = locals_["info"]
            acc["cost"] += info["cost"]
            acc["unsafe"] += info["unsafe_physics_steps"]
            acc["interv"] += info.get("intervention", 0.0)
            acc["n"] += 1
            if locals_["done"]:
                ep["cost"].append(acc["cost"])
                ep["unsafe"].append(acc["unsafe"])
                ep["rate"].append(acc["interv"] / acc["n"])
                acc.update(cost=0.0, unsafe=0, interv=0.0, n=0)

        evaluate_policy(model, env, n_eval_episodes=2, deterministic=True, callback=each_step)
        out.append(
            {
                "eval/mean_cost": np.mean(ep["cost"]),
                "eval/unsafe_physics_steps": np.sum(ep["unsafe"]),
                **({"eval/intervention_rate": np.mean(ep["rate"])} if shielded else {}),
            }
        )
    return out


@pytest.mark.parametrize("shielded", [False, True])
def test_eval_callback_logs_cost_interventions_and_unsafe_steps(shielded: bool, tmp_path) -> None:
    """The tags, read back from the TensorBoard file at each evaluation's step, equal an
    evaluation of the same frozen policy on a like-seeded env with the infos summed by hand;
    SB3's own eval/mean_reward is still there; evaluations.npz has the costs beside SB3's
    arrays. Unshielded, the full-pressure policy pays a cost and unsafe physics steps (the
    tube bursts); shielded, neither, and the shield intervenes."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    seed = 7
    train_env = DummyVecEnv([_make(shielded)])
    model = _frozen_full_pressure_ppo(train_env)
    model.set_logger(configure(str(tmp_path / "tb"), ["tensorboard"]))
    eval_env = DummyVecEnv([_make(shielded)])
    eval_env.seed(seed)
    callback = SafetyEvalCallback(
        eval_env, n_eval_episodes=2, eval_freq=32, log_path=str(tmp_path), deterministic=True
    )
    model.learn(128, callback=callback)
    [events] = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    acc = EventAccumulator(str(events))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    want = _by_hand(shielded, seed, evaluations=4, model=model)
    assert {"eval/mean_reward", *want[0]} <= tags, tags
    assert "eval/intervention_rate" in tags if shielded else "eval/intervention_rate" not in tags
    for tag in want[0]:
        logged = acc.Scalars(tag)
        assert [e.step for e in logged] == [32, 64, 96, 128], tag
        np.testing.assert_allclose([e.value for e in logged], [w[tag] for w in want], rtol=1e-6)
    if shielded:
        assert all(w["eval/mean_cost"] == 0 and w["eval/unsafe_physics_steps"] == 0 for w in want)
        assert all(w["eval/intervention_rate"] > 0.5 for w in want)
    else:
        assert all(w["eval/mean_cost"] > 0 and w["eval/unsafe_physics_steps"] > 0 for w in want)
    saved = np.load(tmp_path / "evaluations.npz")
    assert {"timesteps", "results", "ep_lengths", "costs", "unsafe_physics_steps"} <= set(saved)
    assert saved["costs"].shape == (4, 2) and ("intervention_rates" in saved) == shielded
    np.testing.assert_allclose(saved["costs"].mean(axis=1), [w["eval/mean_cost"] for w in want])


def test_safety_monitor_logs_current_values_whenever_an_off_policy_algorithm_writes(
    tmp_path,
) -> None:
    """SAC writes its log every log_interval episodes, not at SafetyMonitor's history samples:
    each written safety/unsafe_physics_steps is the count at that step (it was the step-0
    sample, 0, while rollout/ep_cost_mean beside it was 41). Unshielded SAC at a short
    budget bursts the tube: every write after a costly episode has unsafe steps."""
    from stable_baselines3 import SAC
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from agents.training.callbacks import SafetyMonitor
    from soft_tube_gym.wrappers import RecordEpisodeCost

    env = RecordEpisodeCost(Monitor(gym.make(soft_tube_gym.ENV_ID, episode_s=0.5)))
    model = SAC("MlpPolicy", env, learning_starts=50, seed=0, verbose=0)
    model.set_logger(configure(str(tmp_path / "tb"), ["tensorboard"]))
    monitor = SafetyMonitor()
    model.learn(400, callback=monitor, log_interval=2)
    [events] = list((tmp_path / "tb").glob("events.out.tfevents.*"))
    acc = EventAccumulator(str(events))
    acc.Reload()
    unsafe = acc.Scalars("safety/unsafe_physics_steps")
    cost = {e.step: e.value for e in acc.Scalars("rollout/ep_cost_mean")}
    assert len(unsafe) == len(cost) >= 3  # one write per log, each with both tags
    values = [e.value for e in unsafe]
    assert values == sorted(values) and values[-1] == monitor.history.unsafe_physics_steps
    assert all(e.value > 0 for e in unsafe if cost[e.step] > 0)
