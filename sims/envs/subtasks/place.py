"""Place: put the held object on its goal and bring the arm back to rest.

Success (MS-HAB): ¬grasped ∧ ‖object − goal‖ ≤ 0.15 m ∧ ee_rest ∧ robot_rest ∧ static ∧
cumulative force < 7500 N; here also the object at rest (``object_at_rest``), so that an object
tossed or falling through the goal sphere does not count (an option: MS-HAB does not check it)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mpahrl.errors import ConfigurationError
from mpahrl.reward.subtask_rewards import place_reward
from sims.envs.subtasks.base import RulesConfig, SubtaskRules


@dataclass(frozen=True)
class PlaceConfig(RulesConfig):
    force_limit: float = 7500.0
    goal_thresh: float = 0.15
    """obj_at_goal: the object within this distance (m) of the goal point."""
    object_at_rest: bool = True
    """Success also needs the object's speed at most ``object_rest_speed`` (deviation from
    MS-HAB, which lets a falling or tossed object pass through the goal sphere)."""
    object_rest_speed: float = 0.05
    """m/s: a falling or tossed object is far faster; a sphere rolling slowly on the table
    (the apple, ~0.02 m/s long after its release) is at rest."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.goal_thresh <= 0 or self.object_rest_speed <= 0:
            raise ConfigurationError("goal_thresh and object_rest_speed must be positive")


class PlaceRules(SubtaskRules):
    type = "place"
    Config = PlaceConfig

    def __init__(self, env, sub, cfg=None) -> None:
        super().__init__(env, sub, cfg)
        self.obj = env.scene_builder.movable_objects[sub.held_object]
        # the object's goal (the TCP target is beside it for a grasp off the centre, a bowl's rim)
        self._goal = torch.as_tensor(sub.target.object_at_goal[1], dtype=torch.float32, device=self.device)

    def grasp_body(self):
        return self.obj

    def observed_object(self):
        return self.obj

    def goal_position(self):
        return self._goal.repeat(self.env.num_envs, 1)

    def evaluate(self, info):
        d = torch.linalg.norm(self.obj.pose.p - info["goal_pos"], dim=1)
        at = d <= self.cfg.goal_thresh
        info["obj_at_goal"] = at
        info["obj_at_rest"] = torch.linalg.norm(self.obj.linear_velocity, dim=1) <= self.cfg.object_rest_speed
        ok = ~info["grasped"] & at & info["ee_rest"] & info["robot_rest"] & info["static"] & info["force_ok"]
        return ok & info["obj_at_rest"] if self.cfg.object_at_rest else ok

    def handoff(self, info):
        return ~info["grasped"] & info["obj_at_goal"]

    def fill_reward_state(self, st, info):
        st.obj = self.obj.pose.p
        st.obj_vel = torch.linalg.norm(self.obj.linear_velocity, dim=1) + torch.linalg.norm(
            self.obj.angular_velocity, dim=1
        )
        st.goal, st.obj_at_goal = info["goal_pos"], info["obj_at_goal"]

    def reward(self, st):
        return place_reward(st)
