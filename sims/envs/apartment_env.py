"""``mpahrl/ApartmentScene-v0``: the Fetch in an apartment, with no task.

The base environment that scene tools (``show-scene``, ``check-scene``) and the subtask
environments build on. ``scene="embedded"`` (default) uses the procedural apartments and
``layout`` picks one (an int, or one per parallel env); ``scene="replicacad"`` uses
mani-skill's ReplicaCAD builder with ``build_config`` (a ReplicaCAD scene config name), and
fails with the download command when those assets are absent.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mpahrl.errors import ConfigurationError
from sims.scenes.apartment_builder import ApartmentSceneBuilder
from sims.scenes.layout import APARTMENT_SIZE, N_LAYOUTS
from sims.scenes.replicacad import replicacad_scene_builder, require_replicacad


@register_env("mpahrl/ApartmentScene-v0", max_episode_steps=1000)
class ApartmentSceneEnv(BaseEnv):
    """Fetch + procedural apartment; reward "none"."""

    SUPPORTED_ROBOTS = ["fetch"]
    SUPPORTED_REWARD_MODES = ["none"]

    def __init__(
        self,
        *args,
        robot_uids: str = "fetch",
        layout: int | list[int] = 0,
        scene: str = "embedded",
        build_config: str | None = None,
        **kwargs,
    ):
        if scene not in ("embedded", "replicacad"):
            raise ConfigurationError(f"unknown scene source {scene!r}: use 'embedded' or 'replicacad'")
        self._scene_source, self._build_config = scene, build_config
        if scene == "replicacad":
            require_replicacad()
        layouts = [layout] if isinstance(layout, (int, np.integer)) else list(layout)
        for l in layouts:
            if not isinstance(l, (int, np.integer)) or not 0 <= int(l) < N_LAYOUTS:
                raise ConfigurationError(f"unknown layout {l!r}: the embedded apartments are 0..{N_LAYOUTS - 1}")
        self._layout_arg = [int(l) for l in layouts]
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    @property
    def _default_sensor_configs(self):
        return []

    @property
    def _default_human_render_camera_configs(self):
        W, H = APARTMENT_SIZE
        pose = sapien_utils.look_at([W / 2, H / 2 - 3.0, 11.0], [W / 2, H / 2, 0.0])
        return CameraConfig("render_camera", pose, 960, 720, 1.0, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())

    def _load_scene(self, options: dict):
        if self._scene_source == "replicacad":
            self.scene_builder = replicacad_scene_builder(self, [self._build_config] if self._build_config else None)
            idx = self.scene_builder.build_config_names_to_idxs[self._build_config] if self._build_config else 0
            self.scene_builder.build([idx] * self.num_envs)
            return
        self.scene_builder = ApartmentSceneBuilder(self)
        n = self.num_envs
        idxs = self._layout_arg * n if len(self._layout_arg) == 1 else self._layout_arg
        if len(idxs) != n:
            raise ConfigurationError(f"layout lists one apartment per env: got {len(idxs)} for {n} envs")
        self.scene_builder.build(idxs)

    def _load_lighting(self, options: dict):
        self.scene.set_ambient_light([0.45, 0.45, 0.45])
        self.scene.add_directional_light([0.3, 0.4, -1.0], [0.9, 0.9, 0.9], shadow=False)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        self.scene_builder.initialize(env_idx)

    def evaluate(self):
        return {}

    def _get_obs_extra(self, info: dict):
        return dict()
