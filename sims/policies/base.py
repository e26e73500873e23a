"""The ``Policy`` protocol (``reset(env)`` after every env reset, ``act(obs, env)`` per step),
two reference policies (zero and random actions), the relabelling wrapper of DART and DAgger
and ``run_episode``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch


class Policy(Protocol):
    def reset(self, env) -> None:
        """Called after every env reset (the policy may read the episode's start)."""

    def act(self, obs, env) -> torch.Tensor:
        """The (13,) action for observation ``obs`` of env ``env``."""


class ZeroPolicy:
    """Does nothing: every action dim 0 (the loitering baseline)."""

    def reset(self, env) -> None:
        pass

    def act(self, obs, env) -> torch.Tensor:
        return torch.zeros(env.action_space.shape[-1])


class RandomPolicy:
    """Uniform random actions from the env's action space (seeded by ``run_episode``)."""

    def reset(self, env) -> None:
        pass

    def act(self, obs, env) -> torch.Tensor:
        return torch.as_tensor(env.action_space.sample())


class RelabelledActions:
    """The expert labels, something else acts: each step the expert chooses an action (kept in
    ``labels``, what behaviour cloning fits) and the env executes, with probability ``beta``,
    that action, else ``learner``'s (DAgger: the states are those the learner's errors lead
    to), plus Gaussian noise of ``std`` times the action space's half range, clipped to it
    (DART). The expert is queried every step, so a closed-loop expert follows the real state
    whoever acted. ``learner`` None is ``beta`` 1: the expert with noise only."""

    def __init__(
        self, expert: Policy, std: float = 0.0, learner: Policy | None = None, beta: float = 1.0, seed: int = 0
    ):
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must lie in [0, 1], got {beta}")
        if std < 0.0:
            raise ValueError(f"the noise std must be >= 0, got {std}")
        self.expert, self.learner, self.std = expert, learner, float(std)
        self.beta = 1.0 if learner is None else float(beta)
        self.gen = torch.Generator().manual_seed(seed)
        self.labels: list[torch.Tensor] = []
        """The expert's action at every step of the current episode."""
        self.learner_steps = 0
        """Steps the learner's action was executed, over every episode since construction."""

    def reset(self, env) -> None:
        self.labels = []
        self.expert.reset(env)
        if self.learner is not None:
            self.learner.reset(env)

    def act(self, obs, env) -> torch.Tensor:
        a = torch.as_tensor(self.expert.act(obs, env), dtype=torch.float32)
        self.labels.append(a.detach().clone().reshape(-1))
        if self.learner is not None and float(torch.rand((), generator=self.gen)) >= self.beta:
            a = torch.as_tensor(self.learner.act(obs, env), dtype=torch.float32).reshape(a.shape)
            self.learner_steps += 1
        lo = torch.as_tensor(env.action_space.low, dtype=torch.float32).reshape(a.shape)
        hi = torch.as_tensor(env.action_space.high, dtype=torch.float32).reshape(a.shape)
        if self.std > 0.0:
            a = a + torch.randn(a.shape, generator=self.gen) * (self.std * 0.5 * (hi - lo))
        return torch.clamp(a, lo, hi)


@dataclass
class EpisodeResult:
    success_once: bool
    success_at_end: bool
    fail: bool
    steps: int
    ret: float
    """Undiscounted return."""
    discounted_return: float
    """Return discounted by ``gamma`` (as training discounts)."""
    info: dict
    """The last step's info (env 0)."""


def run_episode(
    env, policy: Policy, seed: int, gamma: float = 0.99, max_steps: int | None = None, on_step=None
) -> EpisodeResult:
    """One episode of env 0 from ``env.reset(seed=seed)`` until termination, truncation or
    ``max_steps`` (default: the env's horizon); ``on_step(info)`` sees every step's info."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    policy.reset(env)
    horizon = max_steps or getattr(env.unwrapped, "horizon", None) or env.spec.max_episode_steps
    ret = disc_ret = 0.0
    disc, success_once, info = 1.0, False, {}
    for t in range(horizon):
        obs, r, term, trunc, info = env.step(policy.act(obs, env))
        if on_step is not None:
            on_step(info)
        ret += float(r[0])
        disc_ret += disc * float(r[0])
        disc *= gamma
        success_once |= bool(info["success"][0])
        if bool(term[0]) or bool(trunc[0]):
            break
    return EpisodeResult(success_once, bool(info["success"][0]), bool(info["fail"][0]), t + 1, ret, disc_ret, info)
