"""Proof that the Drake Fetch and ManiSkill's SAPIEN Fetch are the same robot.

For a set of configurations (N uniform samples within limits, the rest pose, the all-lower and
all-upper corners, and every joint alone at each of its limits) we compare:

* forward kinematics of every link, and of both TCP notions (``gripper_link`` and MS-HAB's
  finger midpoint): position and rotation error;
* joint structure: names, order, types, world-frame axes and limits;
* self-collision: the set of penetrating link pairs from Drake's query against the contacts
  PhysX generates with the robot placed at that configuration.

Disagreements are collected with enough detail to find the cause. A self-collision
disagreement whose depth is inside ``contact_band`` (both engines call it a near-touch) is
reported but tolerated: two exact convex solvers can differ by float rounding there.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from mpahrl.robot.fetch_spec import FINGER_LINKS, SAPIEN_JOINT_ORDER, FetchSpec


@dataclass(frozen=True)
class KinematicsCheckConfig:
    n: int = 1000
    seed: int = 0
    base_xy: float = 2.0
    """Random base positions are drawn in [-base_xy, base_xy]^2 (m)."""
    pos_tol: float = 1e-5
    rot_tol: float = 1e-5
    axis_tol: float = 1e-5
    limit_tol: float = 1e-6
    contact_band: float = 0.005
    """Self-collision disagreements shallower than this (m) are tolerated (near-touch)."""
    self_collision: bool = True
    max_listed: int = 50
    """At most this many disagreements are listed (all are counted)."""


@dataclass
class Disagreement:
    kind: str
    detail: str
    value: float | None = None
    config_index: int | None = None
    tolerated: bool = False


@dataclass
class KinematicsReport:
    n_configs: int
    config_labels: dict[str, int]
    max_pos_err_m: float
    max_rot_err_rad: float
    worst_pos_link: str
    worst_rot_link: str
    max_axis_err: float
    max_limit_err: float
    self_collision_agreement: float | None
    self_collision_agreement_outside_band: float | None
    self_collision_pair_agreement: float | None
    n_self_colliding_sapien: int | None
    n_self_colliding_drake: int | None
    disagreements: list[Disagreement]
    n_disagreements: int
    passed: bool
    thresholds: dict[str, float]
    drake_urdf: str
    seconds: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["disagreements"] = [asdict(x) for x in self.disagreements]
        return d

    def to_table(self) -> str:
        t = self.thresholds
        lines = [
            "Kinematics consistency: Drake vs SAPIEN (ManiSkill Fetch)",
            f"  Drake model      {self.drake_urdf}",
            "  configurations   "
            + ", ".join(f"{v} {k}" for k, v in self.config_labels.items())
            + f"  (total {self.n_configs})",
            f"  FK position      max {self.max_pos_err_m:.2e} m    (limit {t['pos_tol']:.0e})  worst link {self.worst_pos_link}",
            f"  FK rotation      max {self.max_rot_err_rad:.2e} rad  (limit {t['rot_tol']:.0e})  worst link {self.worst_rot_link}",
            f"  joint axes       max {self.max_axis_err:.2e}      (limit {t['axis_tol']:.0e})",
            f"  joint limits     max {self.max_limit_err:.2e}      (limit {t['limit_tol']:.0e})",
        ]
        if self.self_collision_agreement is not None:
            lines.append(
                f"  self-collision   verdict agreement {self.self_collision_agreement:.4f}, outside +-{t['contact_band'] * 1000:.0f} mm band "
                f"{self.self_collision_agreement_outside_band:.4f}, pair agreement {self.self_collision_pair_agreement:.4f} "
                f"(colliding: SAPIEN {self.n_self_colliding_sapien}, Drake {self.n_self_colliding_drake})"
            )
        if self.disagreements:
            lines.append(f"  disagreements    {self.n_disagreements} (first {len(self.disagreements)} listed)")
            for d in self.disagreements:
                where = f"config {d.config_index}: " if d.config_index is not None else ""
                tol = " [tolerated: near-touch]" if d.tolerated else ""
                lines.append(f"    - {d.kind}: {where}{d.detail}{tol}")
        lines.append("PASS" if self.passed else "FAIL")
        return "\n".join(lines)


def check_configurations(spec: FetchSpec, n: int, seed: int, base_xy: float) -> tuple[np.ndarray, dict[str, int]]:
    """The rest pose, limit corners, each joint alone at each finite limit, then ``n`` samples."""
    rest = spec.rest_qpos
    lo, hi = spec.sample_bounds(base_xy)
    singles = []
    for i in range(spec.nq):
        if spec.continuous[i]:
            continue
        for v in (lo[i], hi[i]):
            q = rest.copy()
            q[i] = v
            singles.append(q)
    rng = np.random.default_rng(seed)
    parts = {
        "rest": rest[None],
        "limit corners": np.stack([lo, hi]),
        "single-joint limits": np.stack(singles),
        "random": spec.sample_uniform(rng, n, base_xy),
    }
    return np.concatenate(list(parts.values())), {k: len(v) for k, v in parts.items()}


def quat_angle(q1: np.ndarray, q2: np.ndarray) -> float:
    """Rotation angle between unit quaternions (wxyz), precise near zero."""
    q1 = q1 / np.linalg.norm(q1)
    q2 = q2 / np.linalg.norm(q2)
    w = q1[0] * q2[0] + q1[1:] @ q2[1:]
    v = q1[0] * q2[1:] - q2[0] * q1[1:] - np.cross(q1[1:], q2[1:])
    return 2.0 * math.atan2(float(np.linalg.norm(v)), abs(float(w)))


_SAPIEN_TYPE = {"revolute_unwrapped": "revolute", "prismatic": "prismatic", "revolute": "continuous"}


def check_kinematics(
    cfg: KinematicsCheckConfig = KinematicsCheckConfig(), drake=None, sapien=None, progress: bool = False
) -> KinematicsReport:
    """Run every comparison; build the engines unless given (``DrakeFetch``, ``SapienFetch``)."""
    from tqdm import tqdm

    from mpahrl.robot.drake_fetch import DrakeFetch
    from mpahrl.robot.sapien_fetch import SapienFetch

    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    drake = drake or DrakeFetch()
    sapien = sapien or SapienFetch(spec=drake.spec)
    seconds["load"] = time.perf_counter() - t0
    spec = drake.spec
    found: list[Disagreement] = []

    # --- structure ---------------------------------------------------------------------
    if set(drake.bodies) != set(sapien.links):
        found.append(
            Disagreement(
                "link_set",
                f"only in Drake: {sorted(set(drake.bodies) - set(sapien.links))}; "
                f"only in SAPIEN: {sorted(set(sapien.links) - set(drake.bodies))}",
            )
        )
    links = sorted(set(drake.bodies) & set(sapien.links))
    if sapien.joint_names != SAPIEN_JOINT_ORDER:
        found.append(Disagreement("joint_order", f"SAPIEN active joints {sapien.joint_names}"))
    s_types = sapien.joint_types()
    for name in spec.joint_names:
        s_t, d_t = _SAPIEN_TYPE.get(s_types[name], s_types[name]), drake.joint_type(name)
        if s_t != d_t:
            found.append(Disagreement("joint_type", f"{name}: SAPIEN {s_t}, Drake {d_t}"))
    s_lo, s_hi = sapien.joint_limits()
    d_lo, d_hi = drake.joint_limits()
    max_limit_err = 0.0
    for i, name in enumerate(spec.joint_names):
        for side, a, b in (("lower", s_lo[i], d_lo[i]), ("upper", s_hi[i], d_hi[i])):
            if np.isinf(a) or np.isinf(b):
                err = 0.0 if a == b else math.inf
            else:
                err = abs(a - b) / max(1.0, abs(a))
            max_limit_err = max(max_limit_err, err)
            if err > cfg.limit_tol:
                found.append(Disagreement("joint_limit", f"{name} {side}: SAPIEN {a:.6g}, Drake {b:.6g}", err))

    # --- configurations ------------------------------------------------------------------
    Q, labels = check_configurations(spec, cfg.n, cfg.seed, cfg.base_xy)
    max_pos, max_rot, max_axis = 0.0, 0.0, 0.0
    worst_pos = worst_rot = ""
    n_coll_s = n_coll_d = verdict_agree = verdict_agree_outside = 0
    pair_total = pair_agree = 0
    fk_time = coll_time = 0.0
    for k, q in enumerate(tqdm(Q, desc="check-kinematics", disable=not progress, unit="cfg")):
        tf = time.perf_counter()
        q_used = sapien.set_qpos(q)  # float32-rounded qpos that PhysX holds
        drake.set_q(q_used, validate=False)
        s_poses, d_poses = sapien.link_poses(), drake.link_poses()
        cfg_pos, cfg_rot, cfg_pos_link, cfg_rot_link = 0.0, 0.0, "", ""
        for name in links:
            (ps, qs), (pd, qd) = s_poses[name], d_poses[name]
            ep, er = float(np.linalg.norm(ps - pd)), quat_angle(qs, qd)
            if ep > cfg_pos:
                cfg_pos, cfg_pos_link = ep, name
            if er > cfg_rot:
                cfg_rot, cfg_rot_link = er, name
        mid_s = 0.5 * (s_poses[FINGER_LINKS[0]][0] + s_poses[FINGER_LINKS[1]][0])
        e_mid = float(np.linalg.norm(mid_s - drake.finger_midpoint()))
        if e_mid > cfg_pos:
            cfg_pos, cfg_pos_link = e_mid, "tcp_finger_midpoint"
        if cfg_pos > max_pos:
            max_pos, worst_pos = cfg_pos, cfg_pos_link
        if cfg_rot > max_rot:
            max_rot, worst_rot = cfg_rot, cfg_rot_link
        if cfg_pos > cfg.pos_tol:
            found.append(Disagreement("fk_position", f"{cfg_pos_link} off by {cfg_pos * 1000:.3f} mm", cfg_pos, k))
        if cfg_rot > cfg.rot_tol:
            found.append(Disagreement("fk_rotation", f"{cfg_rot_link} off by {cfg_rot:.3g} rad", cfg_rot, k))
        if k < 8 or k % 50 == 0:  # axes move with the configuration; a sample suffices
            for name in spec.joint_names:
                ea = float(np.linalg.norm(sapien.joint_axis_world(name) - drake.joint_axis_world(name)))
                max_axis = max(max_axis, ea)
                if ea > cfg.axis_tol:
                    found.append(
                        Disagreement(
                            "joint_axis",
                            f"{name}: SAPIEN {np.round(sapien.joint_axis_world(name), 6)}, "
                            f"Drake {np.round(drake.joint_axis_world(name), 6)}",
                            ea,
                            k,
                        )
                    )
        fk_time += time.perf_counter() - tf

        if cfg.self_collision:
            tc = time.perf_counter()
            s_sep = {frozenset((c.link_a, c.link_b)): c.min_separation for c in sapien.self_contacts(q_used)}
            s_hit = {p for p, sep in s_sep.items() if sep < 0}
            d_depth = {frozenset((p.body_a, p.body_b)): p.depth for p in drake.penetrations()}
            d_hit = set(d_depth)
            n_coll_s += bool(s_hit)
            n_coll_d += bool(d_hit)
            diff = s_hit ^ d_hit
            pair_total += len(s_hit | d_hit)
            pair_agree += len(s_hit & d_hit)
            deep = []
            for pair in sorted(diff, key=sorted):
                depth = -s_sep[pair] if pair in s_hit else d_depth[pair]
                tolerated = depth < cfg.contact_band
                if not tolerated:
                    deep.append(pair)
                who = "SAPIEN only" if pair in s_hit else "Drake only"
                found.append(
                    Disagreement(
                        "self_collision",
                        f"{'/'.join(sorted(pair))} penetrates {depth * 1000:.2f} mm ({who})",
                        depth,
                        k,
                        tolerated,
                    )
                )
            verdict_agree += bool(s_hit) == bool(d_hit)
            verdict_agree_outside += not deep
            coll_time += time.perf_counter() - tc
    seconds["fk"] = fk_time
    seconds["self_collision"] = coll_time
    seconds["total"] = time.perf_counter() - t0

    n = len(Q)
    blocking = [d for d in found if not d.tolerated]
    passed = not blocking and max_pos <= cfg.pos_tol and max_rot <= cfg.rot_tol
    thresholds = {k: getattr(cfg, k) for k in ("pos_tol", "rot_tol", "axis_tol", "limit_tol", "contact_band")}
    listed = sorted(found, key=lambda d: d.tolerated)[: cfg.max_listed]
    return KinematicsReport(
        n_configs=n,
        config_labels=labels,
        max_pos_err_m=max_pos,
        max_rot_err_rad=max_rot,
        worst_pos_link=worst_pos,
        worst_rot_link=worst_rot,
        max_axis_err=max_axis,
        max_limit_err=max_limit_err,
        self_collision_agreement=verdict_agree / n if cfg.self_collision else None,
        self_collision_agreement_outside_band=verdict_agree_outside / n if cfg.self_collision else None,
        self_collision_pair_agreement=(pair_agree / pair_total if pair_total else 1.0) if cfg.self_collision else None,
        n_self_colliding_sapien=n_coll_s if cfg.self_collision else None,
        n_self_colliding_drake=n_coll_d if cfg.self_collision else None,
        disagreements=listed,
        n_disagreements=len(found),
        passed=passed,
        thresholds=thresholds,
        drake_urdf=str(drake.urdf),
        seconds=seconds,
    )
