"""Pick: grasp the object and bring the arm back to rest holding it.

Success (MS-HAB): grasped ∧ ee_rest ∧ robot_rest (0.6 rad over torso, head and arm) ∧ static ∧
cumulative force < 5000 N."""

from __future__ import annotations

from dataclasses import dataclass

from mpahrl.reward.subtask_rewards import pick_reward
from sims.envs.subtasks.base import RulesConfig, SubtaskRules


@dataclass(frozen=True)
class PickConfig(RulesConfig):
    force_limit: float = 5000.0


class PickRules(SubtaskRules):
    type = "pick"
    Config = PickConfig
    carrying_rest_wide = True

    def __init__(self, env, sub, cfg=None) -> None:
        super().__init__(env, sub, cfg)
        self.obj = env.scene_builder.movable_objects[sub.target.target.ignore_bodies[0]]

    def grasp_body(self):
        return self.obj

    def observed_object(self):
        return self.obj

    def evaluate(self, info):
        return info["grasped"] & info["ee_rest"] & info["robot_rest"] & info["static"] & info["force_ok"]

    def handoff(self, info):
        return info["grasped"]

    def fill_reward_state(self, st, info):
        st.obj = self.obj.pose.p

    def reward(self, st):
        return pick_reward(st)
