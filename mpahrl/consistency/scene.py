"""Proof that a scene's Drake twin and its SAPIEN original agree on "the robot touches the scene".

For random robot configurations (base anywhere in the scene's floor box, arm and torso
random within limits) we compare Drake's robot-vs-scene penetration query with the contacts
PhysX generates when the robot is placed at that configuration (one step from a saved
physics state, which is restored afterwards, so nothing in the scene moves between samples).
Configurations within ``band`` of contact (Drake's closest robot-scene signed distance in
(-band, band)) are reported separately: two exact contact solvers may round differently there.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from mpahrl.robot.fetch_spec import BASE_JOINTS, HEAD_JOINTS, TORSO_JOINT
from mpahrl.scene.drake_twin import DrakeSceneTwin, canonical_name


@dataclass(frozen=True)
class SceneCheckConfig:
    n: int = 300
    seed: int = 0
    band: float = 0.01
    arm_random_fraction: float = 0.5
    """Share of configurations with a random arm; the rest keep the rest arm pose."""
    max_listed: int = 20


@dataclass
class SceneDisagreement:
    scene: str
    config_index: int
    sapien_pairs: list[str]
    drake_pairs: list[str]
    closest_distance: float
    in_band: bool


@dataclass
class SceneReport:
    scene: str
    n_configs: int
    n_outside_band: int
    n_colliding_sapien: int
    n_colliding_drake: int
    agreement: float
    agreement_outside_band: float
    disagreements: list[SceneDisagreement]
    n_disagreements: int
    seconds: dict[str, float] = field(default_factory=dict)


class SapienSceneProbe:
    """Places a robot articulation in a cpu PhysX system and reads robot-vs-scene contacts."""

    def __init__(self, px_system, robot) -> None:
        self.px = px_system
        self.robot = robot
        self.robot_links = set(self.robot.get_links())
        self.saved = self.px.pack()

    @classmethod
    def of_env(cls, env) -> "SapienSceneProbe":
        u = env.unwrapped
        return cls(u.scene.px, u.agent.robot._objs[0])

    def contacts(self, q: np.ndarray) -> dict[tuple[str, str], float]:
        self.px.unpack(self.saved)
        self.robot.set_qpos(q.astype(np.float32))
        self.robot.set_qvel(np.zeros(len(q), dtype=np.float32))
        self.px.step()
        out: dict[tuple[str, str], float] = {}
        for c in self.px.get_contacts():
            a, b = c.bodies
            ra, rb = a in self.robot_links, b in self.robot_links
            if ra == rb or not c.points:
                continue
            robot, other = (a, b) if ra else (b, a)
            key = (robot.get_name().split("fetch_", 1)[-1], canonical_name(other.entity.name))
            sep = float(min(p.separation for p in c.points))
            out[key] = min(out.get(key, np.inf), sep)
        self.px.unpack(self.saved)
        return out


def sample_scene_configs(spec, rng: np.random.Generator, n: int, floor_box, arm_random_fraction: float) -> np.ndarray:
    """Base uniform over ``floor_box`` (x0, y0, x1, y1) with random yaw; arm random or rest."""
    Q = np.repeat(spec.rest_qpos[None], n, axis=0)
    x0, y0, x1, y1 = floor_box
    ix, iy, iyaw = (spec.index(j) for j in ("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"))
    Q[:, ix] = rng.uniform(x0, x1, n)
    Q[:, iy] = rng.uniform(y0, y1, n)
    Q[:, iyaw] = rng.uniform(-np.pi, np.pi, n)
    lo, hi = spec.sample_bounds()
    fixed = set(BASE_JOINTS) | {TORSO_JOINT} | set(HEAD_JOINTS)
    arm = spec.indices((TORSO_JOINT,) + tuple(j for j in spec.joint_names if j not in fixed))
    rand = rng.random(n) < arm_random_fraction
    Q[np.ix_(rand, arm)] = rng.uniform(lo[arm], hi[arm], size=(int(rand.sum()), len(arm)))
    return Q


def check_scene(
    env, name: str, floor_box, cfg: SceneCheckConfig = SceneCheckConfig(), twin: DrakeSceneTwin | None = None
) -> SceneReport:
    """Compare Drake and PhysX robot-vs-scene verdicts on ``cfg.n`` configurations of ``env``."""
    t0 = time.perf_counter()
    u = env.unwrapped
    if twin is None:
        twin = DrakeSceneTwin(u.scene.sub_scenes[0], u.agent.robot._objs[0])
    probe = SapienSceneProbe.of_env(env)
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(cfg.seed)
    Q = sample_scene_configs(twin.spec, rng, cfg.n, floor_box, cfg.arm_random_fraction)
    agree = agree_out = n_out = n_s = n_d = 0
    found: list[SceneDisagreement] = []
    for k, q in enumerate(Q):
        s = {p for p, sep in probe.contacts(q).items() if sep < 0}
        twin.set_robot_q(q, validate=False)
        d = {(p.body_a, p.body_b) for p in twin.robot_scene_penetrations()}
        dist = twin.robot_scene_distances(cfg.band)
        closest = min(dist.values(), default=np.inf)
        in_band = bool(np.isfinite(closest) and abs(closest) < cfg.band)
        vs, vd = bool(s), bool(d)
        n_s += vs
        n_d += vd
        agree += vs == vd
        if not in_band:
            n_out += 1
            agree_out += vs == vd
        if vs != vd:
            found.append(
                SceneDisagreement(
                    name, k, sorted("/".join(p) for p in s), sorted("/".join(p) for p in d), float(closest), in_band
                )
            )
    n = len(Q)
    return SceneReport(
        scene=name,
        n_configs=n,
        n_outside_band=n_out,
        n_colliding_sapien=n_s,
        n_colliding_drake=n_d,
        agreement=agree / n,
        agreement_outside_band=agree_out / n_out if n_out else 1.0,
        disagreements=sorted(found, key=lambda x: x.in_band)[: cfg.max_listed],
        n_disagreements=len(found),
        seconds={"build": t_build, "total": time.perf_counter() - t0},
    )


def summarize(reports: list[SceneReport], goal: float = 0.99) -> dict[str, Any]:
    """The JSON object of ``mpahrl check-scene``."""
    n = sum(r.n_configs for r in reports)
    n_out = sum(r.n_outside_band for r in reports)
    agree = sum(r.agreement * r.n_configs for r in reports) / n
    agree_out = sum(r.agreement_outside_band * r.n_outside_band for r in reports) / n_out if n_out else 1.0
    return {
        "layouts": [r.scene for r in reports],
        "n_configs": n,
        "n_outside_band": n_out,
        "agreement": agree_out,
        "agreement_all": agree,
        "goal": goal,
        "passed": agree_out >= goal,
        "per_layout": [{k: v for k, v in asdict(r).items() if k != "disagreements"} for r in reports],
        "disagreements": [asdict(d) for r in reports for d in r.disagreements],
    }
