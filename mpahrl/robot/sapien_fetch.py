"""The Fetch exactly as ManiSkill3 builds it, in a SAPIEN/PhysX scene of its own.

The robot is created through ManiSkill's own ``Fetch`` agent (in its ``Empty-v1`` scene: the
robot and a ground plane), so that URDF loading, SRDF filters, collision bits and materials
are ManiSkill's and not a re-implementation of them. This is the reference that Drake must
match; it is used by the consistency checkers and by the Drake model exporter.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mpahrl.errors import ConfigurationError, EnvironmentSetupError
from mpahrl.robot.fetch_spec import SAPIEN_JOINT_ORDER, FetchSpec, load_fetch_spec

VULKAN_HINT = (
    "SAPIEN needs a Vulkan device even for physics-only runs. Without a GPU that is Mesa's "
    "lavapipe >= 24.3: run `make setup` (as root it installs it), or install "
    "mesa-vulkan-drivers >= 24.3 and libvulkan1 yourself."
)


@dataclass(frozen=True)
class SelfContact:
    """A pair of robot links that PhysX reports as touching (separation < 0 means penetrating)."""

    link_a: str
    link_b: str
    min_separation: float


def default_render_backend() -> str:
    """ManiSkill's "gpu" renderer where CUDA exists, else SAPIEN's cpu renderer (lavapipe)."""
    import torch

    return "gpu" if torch.cuda.is_available() else "cpu"


def make_maniskill_env(env_id: str = "Empty-v1", **kwargs):
    """``gym.make`` a ManiSkill env, turning a missing Vulkan device into a clear error.

    A subtask env with its own ``horizon`` (``rules={"horizon": ...}``) gets its time limit
    from it; ``max_episode_steps`` may only repeat it. A whole-task env (one with a
    ``step_cap``, whose ``horizon`` is the current subtask's) keeps the registered limit."""
    import gymnasium as gym

    import mani_skill.envs  # noqa: F401  (registers the envs)
    from mani_skill.utils.registration import TimeLimitWrapper

    logging.getLogger("mani_skill").setLevel(logging.ERROR)
    kwargs.setdefault("render_backend", default_render_backend())
    limit = kwargs.pop("max_episode_steps", None)
    try:
        env = gym.make(env_id, **kwargs) if limit is None else gym.make(env_id, max_episode_steps=limit, **kwargs)
    except RuntimeError as e:
        if "rendering device" in str(e) or "vk" in str(e).lower():
            raise EnvironmentSetupError(f"{e}. {VULKAN_HINT}") from None
        raise
    horizon = getattr(env.unwrapped, "horizon", None)
    if horizon is not None and not hasattr(env.unwrapped, "step_cap"):
        if limit is not None and int(limit) != horizon:
            env.close()
            raise ConfigurationError(
                f"max_episode_steps={limit} differs from the env's horizon {horizon}; "
                "set rules={'horizon': N} instead"
            )
        w = env
        while isinstance(w, gym.Wrapper):
            if isinstance(w, TimeLimitWrapper):
                w._max_episode_steps = horizon
            w = w.env
    return env


class SapienFetch:
    """A ManiSkill Fetch on the cpu backend, for kinematic queries (FK, contacts).

    Configurations are in SAPIEN order; poses are (position xyz, quaternion wxyz) in the
    world frame, in which the robot's root is fixed at the identity.
    """

    def __init__(self, spec: FetchSpec | None = None, render_backend: str = "none") -> None:
        self.spec = spec or load_fetch_spec()
        self._env = make_maniskill_env(
            "Empty-v1",
            robot_uids="fetch",
            obs_mode="state",
            sim_backend="cpu",
            render_backend=render_backend,
        )
        self._env.reset(seed=0)
        agent = self._env.unwrapped.agent
        self._px = self._env.unwrapped.scene.px
        self.articulation = agent.robot._objs[0]
        prefix = self.articulation.get_links()[0].name[: -len("root")]
        self._prefix = prefix
        self.joint_names = tuple(j.name[len(prefix) :] for j in self.articulation.get_active_joints())
        if self.joint_names != SAPIEN_JOINT_ORDER:
            raise EnvironmentSetupError(
                f"ManiSkill's Fetch has active joints {self.joint_names}, but mpahrl.robot.fetch_spec "
                f"expects {SAPIEN_JOINT_ORDER}. The installed mani-skill is not the tested version."
            )
        self.links = {l.name[len(prefix) :]: l for l in self.articulation.get_links()}
        self.joints = {j.name[len(prefix) :]: j for j in self.articulation.get_joints()}
        self._link_of_component = {l: name for name, l in self.links.items()}

    def close(self) -> None:
        self._env.close()

    def __enter__(self) -> "SapienFetch":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- state ------------------------------------------------------------------------------
    def set_qpos(self, q: np.ndarray) -> np.ndarray:
        """Place the robot at ``q`` (SAPIEN order) with zero velocity; return the qpos PhysX
        actually holds (float32-rounded), which is what any comparison must use."""
        q = self.spec.validate(q)
        self.articulation.set_qpos(q.astype(np.float32))
        self.articulation.set_qvel(np.zeros(self.spec.nq, dtype=np.float32))
        return np.asarray(self.articulation.get_qpos(), dtype=np.float64)

    def link_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World pose of every link: name -> (xyz, wxyz)."""
        out = {}
        for name, link in self.links.items():
            pose = link.get_entity_pose()
            out[name] = (np.asarray(pose.p, dtype=np.float64), np.asarray(pose.q, dtype=np.float64))
        return out

    def self_contacts(self, q: np.ndarray) -> list[SelfContact]:
        """Robot-robot contact pairs at configuration ``q``.

        PhysX generates contacts in the narrow phase of a step, from the poses before the step,
        so one step from ``q`` reports exactly the contacts at ``q``. Pairs within the contact
        offset but not touching come with a positive separation.
        """
        self.set_qpos(q)
        self._px.step()
        out = []
        for c in self._px.get_contacts():
            a = self._link_of_component.get(c.bodies[0])
            b = self._link_of_component.get(c.bodies[1])
            if a is None or b is None or not c.points:
                continue
            out.append(SelfContact(a, b, float(min(p.separation for p in c.points))))
        return out

    # --- model facts ----------------------------------------------------------------------------
    def joint_axis_world(self, name: str) -> np.ndarray:
        """Unit axis of joint ``name`` in the world frame (PhysX joints move along/about local x)."""
        m = self.joints[name].get_global_pose().to_transformation_matrix()
        return np.asarray(m[:3, 0], dtype=np.float64)

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) of the active joints, SAPIEN order."""
        lim = np.concatenate(
            [np.asarray(j.get_limits(), dtype=np.float64) for j in self.articulation.get_active_joints()]
        )
        return lim[:, 0], lim[:, 1]

    def joint_types(self) -> dict[str, str]:
        return {n: self.joints[n].type for n in self.joint_names}

    def collision_hulls(self) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
        """Cooked PhysX convex hulls per link: name -> [(vertices in the link frame, triangles)]."""
        out: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        for name, link in self.links.items():
            hulls = []
            for shape in link.get_collision_shapes():
                if not hasattr(shape, "get_vertices"):
                    raise EnvironmentSetupError(
                        f"link {name!r} has a {type(shape).__name__} collision shape; only convex meshes are exported"
                    )
                v = np.asarray(shape.get_vertices(), dtype=np.float64) * np.asarray(shape.get_scale(), dtype=np.float64)
                m = shape.get_local_pose().to_transformation_matrix()
                v = v @ np.asarray(m[:3, :3]).T + np.asarray(m[:3, 3])
                hulls.append((v, np.asarray(shape.get_triangles(), dtype=np.int64)))
            if hulls:
                out[name] = hulls
        return out

    def collision_filter_groups(self) -> dict[str, tuple[int, int, int, int]]:
        """PhysX collision groups of each link with geometry (group 2: "ignore if a bit is shared")."""
        return {
            name: tuple(int(g) for g in link.get_collision_shapes()[0].get_collision_groups())
            for name, link in self.links.items()
            if link.get_collision_shapes()
        }

    def parent_of(self) -> dict[str, str]:
        """Link name -> parent link name, from the articulation tree."""
        out = {}
        for name, j in self.joints.items():
            child = j.get_child_link()
            parent = j.get_parent_link()
            if child is not None and parent is not None:
                out[child.name[len(self._prefix) :]] = parent.name[len(self._prefix) :]
        return out
