"""Soft Actor-Critic (Haarnoja et al. 2018) for the CartPole reproduction, in PyTorch.

The learner of the paper's Gym tasks ("modified RL-VLM-F SAC"): a tanh-squashed diagonal
Gaussian actor and a double-Q critic with a Polyak-averaged target, and a learned entropy
temperature. Sizes follow the paper's appendix (3 hidden layers of 256 units with tanh, Adam
3e-4 for actor and critic); the rest follows RL-VLM-F's SAC config (discount 0.99, target
rate 0.005 every 2 updates, initial temperature 0.1, temperature lr 1e-4, log-std in
[-5, 2]). The batch size is a parameter (the paper's 512 by default).

The agent knows nothing about AR3L: :meth:`SAC.update` takes a batch of transitions whose
rewards the caller chose (the service's relabelled rewards, or the ground truth for the
oracle row).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


def mlp(inputs: int, outputs: int, hidden: int, depth: int) -> nn.Sequential:
    """``depth`` hidden Linear+Tanh layers of ``hidden`` units, then a Linear output."""
    layers = []
    width = inputs
    for _ in range(depth):
        layers += [nn.Linear(width, hidden), nn.Tanh()]
        width = hidden
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """obs (B, obs_dim) -> tanh-squashed Gaussian over actions in [-1, 1]^action_dim."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: int, depth: int) -> None:
        super().__init__()
        self.trunk = mlp(obs_dim, 2 * action_dim, hidden, depth)
        self.log_std_min, self.log_std_max = -5.0, 2.0

    def forward(self, obs: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.trunk(obs).chunk(2, dim=-1)  # (B, A) each
        log_std = torch.tanh(log_std)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1)
        return mean, log_std

    def sample(self, obs: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action (B, A) and its log-probability (B, 1)."""
        mean, log_std = self(obs)
        std = log_std.exp()
        pre_tanh = mean + std * torch.randn_like(mean)
        action = torch.tanh(pre_tanh)
        log_prob = (-0.5 * ((pre_tanh - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(
            -1, keepdim=True
        )
        # log |d tanh(u) / du| = 2 * (log 2 - u - softplus(-2u)), numerically stable.
        log_prob -= (2 * (np.log(2.0) - pre_tanh - F.softplus(-2 * pre_tanh))).sum(-1, keepdim=True)
        return action, log_prob


class DoubleQ(nn.Module):
    """(obs (B, obs_dim), action (B, A)) -> two Q estimates (B, 1) each."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: int, depth: int) -> None:
        super().__init__()
        self.q1 = mlp(obs_dim + action_dim, 1, hidden, depth)
        self.q2 = mlp(obs_dim + action_dim, 1, hidden, depth)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, action], dim=-1)
        return self.q1(x), self.q2(x)


@dataclass
class SACConfig:
    hidden: int = 256
    depth: int = 3
    learning_rate: float = 3e-4
    alpha_learning_rate: float = 1e-4
    init_temperature: float = 0.1
    discount: float = 0.99
    target_rate: float = 0.005
    target_every: int = 2
    batch_size: int = 512


class SAC:
    """The agent: :meth:`act` for rollouts, :meth:`update` for one gradient step."""

    def __init__(self, obs_dim: int, action_dim: int, config: SACConfig, seed: int) -> None:
        torch.manual_seed(seed)
        self.config = config
        self.actor = Actor(obs_dim, action_dim, config.hidden, config.depth)
        self.critic = DoubleQ(obs_dim, action_dim, config.hidden, config.depth)
        self.critic_target = DoubleQ(obs_dim, action_dim, config.hidden, config.depth)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.log_alpha = torch.tensor(np.log(config.init_temperature), requires_grad=True)
        self.target_entropy = -float(action_dim)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.learning_rate)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.learning_rate)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=config.alpha_learning_rate)
        self.updates = 0

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions (N, A) in [-1, 1] for observations (N, obs_dim)."""
        o = torch.as_tensor(obs, dtype=torch.float32)
        if deterministic:
            mean, _ = self.actor(o)
            return torch.tanh(mean).numpy()
        action, _ = self.actor.sample(o)
        return action.numpy()

    def update(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        not_done: np.ndarray,
    ) -> Dict[str, float]:
        """One SAC update on a batch: obs/next_obs (B, obs_dim), action (B, A), reward and
        not_done (B,) (not_done = 0 only at a true termination; time-limit ends bootstrap)."""
        o = torch.as_tensor(obs, dtype=torch.float32)
        a = torch.as_tensor(action, dtype=torch.float32)
        r = torch.as_tensor(reward, dtype=torch.float32).reshape(-1, 1)
        o2 = torch.as_tensor(next_obs, dtype=torch.float32)
        nd = torch.as_tensor(not_done, dtype=torch.float32).reshape(-1, 1)
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self.actor.sample(o2)
            q1_t, q2_t = self.critic_target(o2, a2)
            target = r + nd * self.config.discount * (torch.min(q1_t, q2_t) - alpha * logp2)
        q1, q2 = self.critic(o, a)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        new_a, logp = self.actor.sample(o)
        q1_pi, q2_pi = self.critic(o, new_a)
        actor_loss = (alpha * logp - torch.min(q1_pi, q2_pi)).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        alpha_loss = (self.log_alpha.exp() * (-logp.detach() - self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()

        self.updates += 1
        if self.updates % self.config.target_every == 0:
            with torch.no_grad():
                for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                    tp.mul_(1 - self.config.target_rate).add_(p, alpha=self.config.target_rate)
        return {
            "critic_loss": float(critic_loss),
            "actor_loss": float(actor_loss),
            "alpha": float(alpha),
        }
