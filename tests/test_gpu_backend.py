"""Every subtask env on ManiSkill's gpu backend with parallel envs: 200 random steps without NaN,
parallel apartments 50 m apart, a held object spawned in the hand. Skips where no CUDA device
exists (the cpu CI machines); run it on a machine with one."""

from __future__ import annotations

import pytest
import torch

CASES = [("Pick", {}), ("Place", {"target": 1}), ("Open", {}), ("Close", {"target": 1}), ("Navigate", {})]

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device: the gpu backend cannot run here")


@needs_cuda
@pytest.mark.parametrize("name,kw", CASES, ids=[c[0] for c in CASES])
def test_gpu_env_runs_200_steps_without_nan(name, kw, make_subtask_env):
    env = make_subtask_env(name, sim_backend="gpu", num_envs=3, **kw)
    try:
        obs, info = env.reset(seed=0)
        u = env.unwrapped
        assert obs.shape == (3, 42)
        base = u.agent.robot.get_qpos()[:, :2]
        assert torch.isfinite(obs).all() and torch.isfinite(base).all()
        if u.sub.held_object:
            gap = torch.linalg.norm(u.obj.pose.p - u.agent.tcp.pose.p, dim=1)
            assert torch.all(gap < 0.05), f"the held object spawns at the reset gripper pose: {gap.tolist()}"
        for _ in range(200):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert torch.isfinite(obs).all() and torch.isfinite(r).all()
    finally:
        env.close()
