"""Shielded PPO on the soft tube, in one file that reads top to bottom (CleanRL's style).

The agent sets the chamber pressure of a batch of tubes; the material-safety shield
(``soft_tube_gym/SoftTubeShielded-v0``) projects every pressure onto the safe set before the
physics sees it, so training never leaves it. The script collects rollouts, computes GAE
advantages, runs clipped-PPO updates, and prints per iteration the episode return, the
episode cost (``info["cost"]``: 0 under the shield) and how often the shield intervened.

    python examples/ppo_shielded.py                      # 200k control steps, a few minutes
    python examples/ppo_shielded.py --total-timesteps 20000 --num-envs 4

Everything here is plain PyTorch; the package supplies only the environment.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from torch import nn
from torch.distributions import Normal

import soft_tube_gym

# --- 1. Settings ---------------------------------------------------------------------------------
parser = argparse.ArgumentParser(
    description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
)
parser.add_argument("--total-timesteps", type=int, default=200_000, help="control steps, all envs")
parser.add_argument("--num-envs", type=int, default=8, help="tubes stepped together")
parser.add_argument("--num-steps", type=int, default=256, help="control steps per env per rollout")
parser.add_argument("--learning-rate", type=float, default=3e-4)
parser.add_argument("--gamma", type=float, default=0.99)
parser.add_argument("--gae-lambda", type=float, default=0.95)
parser.add_argument("--update-epochs", type=int, default=10)
parser.add_argument("--num-minibatches", type=int, default=8)
parser.add_argument("--clip-coef", type=float, default=0.2)
parser.add_argument("--ent-coef", type=float, default=0.0)
parser.add_argument("--vf-coef", type=float, default=0.5)
parser.add_argument("--max-grad-norm", type=float, default=0.5)
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
for name in ("total_timesteps", "num_envs", "num_steps", "update_epochs", "num_minibatches"):
    if getattr(args, name) < 1:
        parser.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
for name, low, high in (
    ("learning_rate", 0.0, None), ("gamma", 0.0, 1.0), ("gae_lambda", 0.0, 1.0),
    ("clip_coef", 0.0, None), ("max_grad_norm", 0.0, None),
):  # fmt: skip
    value = getattr(args, name)
    if not (value > low and (high is None or value <= high)):
        span = f"in ({low:g}, {high:g}]" if high is not None else f"> {low:g}"
        parser.error(f"--{name.replace('_', '-')} must be {span}, got {value:g}")
if args.seed < 0 or args.ent_coef < 0 or args.vf_coef < 0:
    parser.error("--seed, --ent-coef and --vf-coef must not be negative")
batch_size = args.num_envs * args.num_steps
if batch_size % args.num_minibatches:
    parser.error(f"--num-minibatches ({args.num_minibatches}) must divide the batch ({batch_size})")
if args.total_timesteps < batch_size:
    parser.error(
        f"--total-timesteps ({args.total_timesteps}) is less than one rollout of "
        f"--num-envs x --num-steps = {batch_size} control steps"
    )
minibatch_size = batch_size // args.num_minibatches
iterations = args.total_timesteps // batch_size  # whole rollouts: the rest is dropped

torch.manual_seed(args.seed)
torch.set_num_threads(1)  # small networks train fastest on one thread

# --- 2. The environment: a batch of shielded tubes --------------------------------------------
# SAME_STEP: an ended episode resets in the step that ends it, so every stored step is real
envs = gym.make_vec(
    soft_tube_gym.SHIELDED_ENV_ID,
    num_envs=args.num_envs,
    vectorization_mode="vector_entry_point",
    autoreset_mode=AutoresetMode.SAME_STEP,
)
obs_dim = envs.single_observation_space.shape[0]
act_dim = envs.single_action_space.shape[0]


# --- 3. The agent: a Gaussian policy and a value function --------------------------------------
def layer(n_in: int, n_out: int, std: float = np.sqrt(2)) -> nn.Linear:
    """An orthogonally initialised linear layer (as in CleanRL and SB3)."""
    linear = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(linear.weight, std)
    nn.init.zeros_(linear.bias)
    return linear


class Agent(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.critic = nn.Sequential(
            layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, 1, 1.0)
        )
        self.actor_mean = nn.Sequential(
            layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, act_dim, 0.01)
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def act(self, x: torch.Tensor, action: torch.Tensor | None = None):
        mean = self.actor_mean(x)
        dist = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x)


agent = Agent()
optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

# --- 4. Rollout storage ------------------------------------------------------------------------
obs_buf = torch.zeros((args.num_steps, args.num_envs, obs_dim))
act_buf = torch.zeros((args.num_steps, args.num_envs, act_dim))
logp_buf = torch.zeros((args.num_steps, args.num_envs))
rew_buf = torch.zeros((args.num_steps, args.num_envs))
done_buf = torch.zeros((args.num_steps, args.num_envs))
val_buf = torch.zeros((args.num_steps, args.num_envs))

# per-tube running sums of the episode under way, and the finished episodes' totals
ep_return = np.zeros(args.num_envs)
ep_cost = np.zeros(args.num_envs)
ep_interventions = np.zeros(args.num_envs)
ep_length = np.zeros(args.num_envs)
unsafe_physics_steps = 0


def this_step(info: dict, key: str, done: np.ndarray) -> np.ndarray:
    """``info[key]`` of the step just taken, per tube. A tube whose episode ended has its row
    of ``info`` already the reset's: its step is in ``info["final_info"]``."""
    value = np.zeros(len(done))
    if key in info:
        value[~done] = np.asarray(info[key], dtype=float)[~done]
    if done.any() and key in info["final_info"]:
        value[done] = np.asarray(info["final_info"][key], dtype=float)[done]
    return value


print(
    f"training {iterations * batch_size} control steps: {iterations} iterations of "
    f"{args.num_envs} tubes x {args.num_steps} steps",
    flush=True,
)


# --- 5. Training -------------------------------------------------------------------------------
next_obs, _ = envs.reset(seed=args.seed)
next_obs = torch.as_tensor(next_obs)
next_done = torch.zeros(args.num_envs)
start = time.perf_counter()
for iteration in range(1, iterations + 1):
    finished: list[tuple[float, float, float]] = []  # (return, cost, intervention rate)
    for step in range(args.num_steps):
        obs_buf[step], done_buf[step] = next_obs, next_done
        with torch.no_grad():
            action, logp, _, value = agent.act(next_obs)
        act_buf[step], logp_buf[step], val_buf[step] = action, logp, value.flatten()
        # the env clips the action to [-1, 1]; the shield then makes the pressure safe
        next_obs, reward, terminated, truncated, info = envs.step(action.numpy())
        done = terminated | truncated
        rew_buf[step] = torch.as_tensor(reward, dtype=torch.float32)
        next_obs = torch.as_tensor(next_obs)
        next_done = torch.as_tensor(done, dtype=torch.float32)

        # bookkeeping of the step just taken
        ep_return += reward
        ep_cost += this_step(info, "cost", done)
        ep_interventions += this_step(info, "intervention", done)
        ep_length += 1
        unsafe_physics_steps += int(this_step(info, "unsafe_physics_steps", done).sum())
        for i in np.flatnonzero(done):
            finished.append((ep_return[i], ep_cost[i], ep_interventions[i] / ep_length[i]))
            ep_return[i] = ep_cost[i] = ep_interventions[i] = ep_length[i] = 0.0

    # GAE: advantages from the rewards and the value estimates, bootstrapped at the end
    with torch.no_grad():
        next_value = agent.value(next_obs).flatten()
        advantages = torch.zeros_like(rew_buf)
        last_gae = torch.zeros(args.num_envs)
        for t in reversed(range(args.num_steps)):
            if t == args.num_steps - 1:
                not_done, following = 1.0 - next_done, next_value
            else:
                not_done, following = 1.0 - done_buf[t + 1], val_buf[t + 1]
            delta = rew_buf[t] + args.gamma * following * not_done - val_buf[t]
            last_gae = delta + args.gamma * args.gae_lambda * not_done * last_gae
            advantages[t] = last_gae
        returns = advantages + val_buf

    # PPO: several epochs of clipped policy-gradient and value updates on minibatches
    b_obs, b_act = obs_buf.reshape(-1, obs_dim), act_buf.reshape(-1, act_dim)
    b_logp, b_adv = logp_buf.reshape(-1), advantages.reshape(-1)
    b_ret, b_val = returns.reshape(-1), val_buf.reshape(-1)
    for _epoch in range(args.update_epochs):
        for idx in torch.randperm(batch_size).split(minibatch_size):
            _, new_logp, entropy, new_value = agent.act(b_obs[idx], b_act[idx])
            ratio = (new_logp - b_logp[idx]).exp()
            adv = (b_adv[idx] - b_adv[idx].mean()) / (b_adv[idx].std() + 1e-8)
            pg_loss = torch.max(
                -adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
            ).mean()
            v_loss = 0.5 * ((new_value.flatten() - b_ret[idx]) ** 2).mean()
            loss = pg_loss - args.ent_coef * entropy.mean() + args.vf_coef * v_loss
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
            optimizer.step()

    # one line per iteration: what a safe-RL reader watches
    steps = iteration * batch_size
    if finished:
        ret, cost, rate = (float(np.mean(col)) for col in zip(*finished, strict=True))
        summary = f"return {ret:8.2f}  cost {cost:4.1f}  intervention rate {rate:.2f}"
    else:
        summary = "no episode finished yet"
    print(f"steps {steps:>8}  {summary}  ({time.perf_counter() - start:.0f} s)", flush=True)

envs.close()
print(f"done: {iterations * batch_size} control steps, {unsafe_physics_steps} unsafe physics steps")
