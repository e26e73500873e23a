"""Open and Close of an articulated fixture (a drawer or a door) by its handle.

Success (MS-HAB): the joint past ``lower + f * range`` (Open: f the task's open fraction, 0.9
drawer / 0.75 fridge; Close: below ``lower + 0.01 * range``) ∧ ee_rest ∧ robot_rest ∧ static ∧
cumulative force < 10 000 N; Close here also requires ``closed_near`` (the TCP came within
0.3 m of the handle once the fixture was shut), so that slamming it from afar does not count.

Fixture facts come from the articulation itself: the joint's limits and type (the ideal speed
is MS-HAB's 2 for a door and 1 for a drawer), the handle link and point."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mani_skill.utils.structs.pose import Pose
from mpahrl.reward.subtask_rewards import close_reward, open_reward
from mpahrl.tasks.schema import CLOSE_FRACTION
from sims.envs.subtasks.base import RulesConfig, SubtaskRules

IDEAL_SPEED = {"revolute": 2.0, "prismatic": 1.0}
"""MS-HAB's ideal joint speed of the slow-motion reward term, by joint type (fridge door 2, drawer 1)."""


@dataclass(frozen=True)
class ArticulationConfig(RulesConfig):
    force_limit: float = 10000.0


@dataclass(frozen=True)
class OpenConfig(ArticulationConfig):
    pass


@dataclass(frozen=True)
class CloseConfig(ArticulationConfig):
    require_closed_near: bool = True
    """Success needs closed_near (deviation from MS-HAB, whose success does not; its reward does)."""
    closed_near_dist: float = 0.3
    """closed_near: the TCP within this distance (m) of the handle while the fixture is shut."""


class _ArticulationRules(SubtaskRules):
    def __init__(self, env, sub, cfg=None) -> None:
        super().__init__(env, sub, cfg)
        self.art_name = sub.articulation
        self.art = env.scene_builder.articulations[self.art_name]
        fixture = env.ctx.layout.fixture(self.art_name)
        link = fixture.links[0]
        self.handle_link = next(l for l in self.art.get_links() if l.name.endswith(link.name))
        # the link is built in the fixture frame at q = 0: the handle's fixture point is its link point
        self._handle_offset = torch.as_tensor(fixture.handle.center, dtype=torch.float32, device=self.device)
        joint = self.art.get_active_joints()[0]
        lo, hi = (float(v) for v in self.art.get_qlimits()[0, 0].tolist())
        self.art_range = (lo, hi)
        self.ideal_speed = IDEAL_SPEED["prismatic" if joint.type[0] == "prismatic" else "revolute"]
        self.art_target = lo + self._fraction(env) * (hi - lo)

    def _fraction(self, env) -> float:
        raise NotImplementedError

    def grasp_body(self):
        return self.handle_link

    def handle_point(self) -> torch.Tensor:
        """(N, 3) world position of the handle point."""
        return (self.handle_link.pose * Pose.create_from_pq(p=self._handle_offset.expand(self.env.num_envs, 3))).p

    def goal_position(self):
        return self.handle_point()

    def joint_position(self) -> torch.Tensor:
        return self.art.get_qpos()[:, 0]

    def fill_reward_state(self, st, info):
        st.goal = info["goal_pos"]
        st.art_q, st.art_qvel = self.art.get_qpos()[:, 0], self.art.get_qvel()[:, 0]
        st.art_range, st.art_target = self.art_range, self.art_target
        st.ideal_speed = self.ideal_speed

    def handoff(self, info):
        return info["articulation_done"]


class OpenRules(_ArticulationRules):
    type = "open"
    Config = OpenConfig

    def __init__(self, env, sub, cfg=None) -> None:
        super().__init__(env, sub, cfg)
        self.inner_object = _object_inside(env, sub)

    def _fraction(self, env) -> float:
        return env.ctx.task.articulation(self.art_name).open_fraction

    def observed_object(self):
        """MS-HAB's Open observes the object that is later picked from inside the articulation."""
        return self.inner_object

    def evaluate(self, info):
        done = self.joint_position() > self.art_target
        info["articulation_done"] = done
        return done & info["ee_rest"] & info["robot_rest"] & info["static"] & info["force_ok"]

    def reward(self, st):
        return open_reward(st)


class CloseRules(_ArticulationRules):
    type = "close"
    Config = CloseConfig

    def __init__(self, env, sub, cfg=None) -> None:
        super().__init__(env, sub, cfg)
        self.closed_near = torch.zeros(env.num_envs, dtype=torch.bool, device=self.device)

    def _fraction(self, env) -> float:
        return CLOSE_FRACTION

    def reset(self, env_idx):
        self.closed_near[env_idx] = False

    def state_dict(self):
        return {"closed_near": self.closed_near.clone()}

    def load_state_dict(self, d):
        self.closed_near = d["closed_near"].clone().to(self.device)

    def evaluate(self, info):
        done = self.joint_position() < self.art_target
        info["articulation_done"] = done
        d_h = torch.linalg.norm(info["tcp"] - info["goal_pos"], dim=1)
        self.closed_near = done & (self.closed_near | (d_h <= self.cfg.closed_near_dist))
        info["closed_near"] = self.closed_near.clone()
        ok = done & info["ee_rest"] & info["robot_rest"] & info["static"] & info["force_ok"]
        return ok & self.closed_near if self.cfg.require_closed_near else ok

    def fill_reward_state(self, st, info):
        super().fill_reward_state(st, info)
        st.closed_near = info["closed_near"]

    def reward(self, st):
        return close_reward(st)


def _object_inside(env, sub):
    """The object the chain picks next from this articulation's receptacles (None: none)."""
    chain = env.ctx.task.subtasks
    names = {r.name for r in env.ctx.layout.fixture(sub.articulation).receptacles}
    for s in chain[sub.index + 1 :]:
        if s.type == "pick" and env.ctx.task.object(s.object).start_receptacle in names:
            return env.scene_builder.movable_objects.get(s.object)
    return None
