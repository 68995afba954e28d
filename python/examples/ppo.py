"""Single-file multi-agent PPO (MAPPO-style, shared actor) against towline's
vectorized training plane, in PyTorch. CleanRL-shaped: one file, top to bottom.

    python examples/ppo.py --episodes 32 --robots 2 --updates 200

Each robot acts from its own observation (vector + ego grids) with one shared
actor; the critic sees the robot's observation plus the episode's privileged
values. Truncated episodes are bootstrapped from `final_observation`.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn as nn

import towline


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=32, help="episodes in the batch (E)")
    p.add_argument("--robots", type=int, default=2, help="robots per episode (n)")
    p.add_argument("--scenario", default="random")
    p.add_argument("--steps", type=int, default=64, help="rollout length per update")
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument("--entropy-coef", type=float, default=0.003)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--server", help="host:port of a running server (with --trainer-token); default: launch one")
    p.add_argument("--trainer-token")
    return p.parse_args()


class Encoder(nn.Module):
    """Ego grids (3×57×57) through a small CNN, the vector through an MLP."""

    def __init__(self, extra: int = 0):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=2), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            conv_out = self.conv(torch.zeros(1, 3, 57, 57)).shape[1]
        self.mlp = nn.Sequential(nn.Linear(10 + extra, 64), nn.ReLU())
        self.out = nn.Sequential(nn.Linear(conv_out + 64, 128), nn.ReLU())

    def forward(self, vector, grids):
        return self.out(torch.cat([self.conv(grids), self.mlp(vector)], dim=-1))


class Agent(nn.Module):
    """The shared decentralized actor (own observation only) and a critic that
    also sees the episode's privileged values."""

    def __init__(self, privileged: int, low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.actor_body, self.critic_body = Encoder(), Encoder(extra=privileged)
        self.mean = nn.Linear(128, 3)
        self.log_std = nn.Parameter(torch.full((3,), -0.5))
        self.value = nn.Linear(128, 1)
        self.register_buffer("low", torch.as_tensor(low))
        self.register_buffer("high", torch.as_tensor(high))

    def dist(self, vector, grids):
        mean = self.mean(self.actor_body(vector, grids))
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def value_of(self, vector, grids, privileged):
        return self.value(self.critic_body(torch.cat([vector, privileged], dim=-1), grids)).squeeze(-1)

    def command(self, action):
        """Actions in units of the limits ([-1, 1] per side) as commands."""
        mid, half = (self.high + self.low) / 2, (self.high - self.low) / 2
        return (mid + half * action.clamp(-1, 1)).detach().cpu().numpy()


def flat(obs, robots):
    """Batch observations → per-agent tensors (E·n rows)."""
    e = obs["vector"].shape[0]
    vector = torch.as_tensor(obs["vector"]).reshape(e * robots, 10)
    grids = torch.as_tensor(obs["grids"]).reshape(e * robots, 3, 57, 57).float()
    privileged = torch.as_tensor(obs["privileged"]).repeat_interleave(robots, dim=0)
    return vector, grids, privileged


def main():
    args = parse_args()
    torch.manual_seed(args.seed)
    server = None
    if args.server:
        address, token = args.server, args.trainer_token
    else:
        server = towline.launch()
        address, token = server.address, server.trainer_token
    env = towline.vector.TowlineVectorEnv(
        address, token, episodes=args.episodes, robots=args.robots, scenario=args.scenario, seed=args.seed << 20
    )
    e, n, t_len = args.episodes, args.robots, args.steps
    a_count = e * n
    agent = Agent(env.spec.privileged_dim(n), env.spec.command_low, env.spec.command_high)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.lr, eps=1e-5)
    obs, _ = env.reset(seed=args.seed << 20)
    finished, successes, start = 0, 0, time.time()
    for update in range(1, args.updates + 1):
        buf = {k: [] for k in ("vector", "grids", "privileged", "action", "logp", "value", "reward", "done", "bootstrap")}
        for _ in range(t_len):
            vector, grids, privileged = flat(obs, n)
            with torch.no_grad():
                d = agent.dist(vector, grids)
                action = d.sample()
                value = agent.value_of(vector, grids, privileged)
            next_obs, rewards, terminated, truncated, infos = env.step(agent.command(action).reshape(e, n, 3))
            # A truncated episode is bootstrapped from its true last state.
            bootstrap = torch.zeros(a_count)
            if "final_observation" in infos:
                for k in np.flatnonzero(infos["_final_observation"]):
                    info = infos["final_info"][k]
                    finished += 1
                    successes += info["metrics"]["success"]
                    if truncated[k]:
                        f = infos["final_observation"][k]
                        fv, fg, fp = flat({key: f[key][None] for key in ("vector", "grids", "privileged")}, n)
                        with torch.no_grad():
                            bootstrap[k * n : (k + 1) * n] = args.gamma * agent.value_of(fv, fg, fp)
            for key, v in (("vector", vector), ("grids", grids), ("privileged", privileged), ("action", action),
                           ("logp", d.log_prob(action).sum(-1)), ("value", value)):
                buf[key].append(v)
            buf["reward"].append(torch.as_tensor(rewards).repeat_interleave(n) + bootstrap)
            buf["done"].append(torch.as_tensor(terminated | truncated).repeat_interleave(n).float())
            obs = next_obs
        with torch.no_grad():
            last_value = agent.value_of(*flat(obs, n))
        values, rewards, dones = (torch.stack(buf[k]) for k in ("value", "reward", "done"))
        advantages = torch.zeros_like(rewards)
        gae = torch.zeros(a_count)
        for t in reversed(range(t_len)):
            next_value = last_value if t == t_len - 1 else values[t + 1]
            delta = rewards[t] + args.gamma * next_value * (1 - dones[t]) - values[t]
            gae = delta + args.gamma * args.gae_lambda * (1 - dones[t]) * gae
            advantages[t] = gae
        returns = (advantages + values).reshape(-1)
        b = {k: torch.cat(buf[k]) for k in ("vector", "grids", "privileged", "action", "logp")}
        adv = advantages.reshape(-1)
        rows = adv.shape[0]
        size = rows // args.minibatches
        for _ in range(args.epochs):
            for idx in torch.randperm(rows).split(size):
                d = agent.dist(b["vector"][idx], b["grids"][idx])
                logp = d.log_prob(b["action"][idx]).sum(-1)
                ratio = (logp - b["logp"][idx]).exp()
                a = (adv[idx] - adv[idx].mean()) / (adv[idx].std() + 1e-8)
                pg = -torch.min(ratio * a, ratio.clamp(1 - args.clip, 1 + args.clip) * a).mean()
                v_loss = 0.5 * (agent.value_of(b["vector"][idx], b["grids"][idx], b["privileged"][idx]) - returns[idx]).pow(2).mean()
                loss = pg + v_loss - args.entropy_coef * d.entropy().sum(-1).mean()
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                optimizer.step()
        steps = update * t_len * a_count
        rate = successes / finished if finished else float("nan")
        print(
            f"update {update}: {steps} agent-steps, {steps / (time.time() - start):.0f}/s, "
            f"reward {rewards.mean():.4f}, episodes {finished}, success {rate:.2f}, "
            f"policy loss {pg.item():.4f}, value loss {v_loss.item():.4f}",
            flush=True,
        )
    env.close()
    if server is not None:
        server.close()


if __name__ == "__main__":
    main()
