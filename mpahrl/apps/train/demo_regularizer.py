"""PPO that keeps the demonstrations in its objective (DAPG's demo term, alternated).

Started from a clone, plain PPO drifts off the few successes the clone has before its critic
can rank them (results/README.md: Open drawer).
DAPG (Rajeswaran et al., 2018) adds the demos' log-likelihood to the policy-gradient loss with
a weight that decays each update. Here the term is a separate step: after every PPO update,
``steps`` minibatch steps of the actor's mean on the demos' negative log-likelihood, at a
learning rate ``lr * decay**k`` (k: updates done), so the pull towards the expert fades as
RL takes over. The log-std is left to PPO (the demos' spread would shrink it).
"""

from __future__ import annotations

import torch
from stable_baselines3.common.callbacks import BaseCallback

from mpahrl.apps.train.demos import Transitions, actor_parameters, demo_nll, demo_tensors


class DemoRegularizer(BaseCallback):
    """After each PPO update (at the start of the next rollout), ``steps`` Adam steps of the
    actor's mean on the demos' NLL with learning rate ``lr * decay**(k - 1)`` after update k.
    The update count comes from ``num_timesteps``, so a resumed run continues the decay (its
    Adam moments start afresh)."""

    def __init__(self, demos: Transitions, vecnorm, steps: int, lr: float, decay: float, batch_size: int, seed: int):
        super().__init__()
        self.demos, self.vecnorm = demos, vecnorm
        self.steps, self.lr, self.decay, self.batch_size = int(steps), float(lr), float(decay), int(batch_size)
        self.gen = torch.Generator().manual_seed(int(seed))
        self.opt = None
        self.history: list[tuple[int, float, float]] = []  # (update, lr, mean NLL)

    def _on_training_start(self) -> None:
        self.opt = torch.optim.Adam(actor_parameters(self.model, fit_std=False), lr=self.lr)

    def _on_rollout_start(self) -> None:
        per_rollout = self.model.n_steps * self.model.n_envs
        k = self.model.num_timesteps // per_rollout  # updates done so far
        if k < 1 or self.steps < 1:
            return
        lr = self.lr * self.decay ** (k - 1)
        for group in self.opt.param_groups:
            group["lr"] = lr
        obs, act = demo_tensors(self.model, self.demos, self.vecnorm)  # today's normalization
        self.model.policy.set_training_mode(True)
        total = 0.0
        for _ in range(self.steps):
            b = torch.randint(len(obs), (min(self.batch_size, len(obs)),), generator=self.gen)
            loss = demo_nll(self.model, obs[b], act[b])
            self.opt.zero_grad()
            loss.backward()
            self.opt.step()
            total += float(loss.item())
        self.model.policy.set_training_mode(False)
        self.history.append((k, lr, total / self.steps))
        self.logger.record("bc/reg_nll", total / self.steps)
        self.logger.record("bc/reg_lr", lr)

    def _on_step(self) -> bool:
        return True
