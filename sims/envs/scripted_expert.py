"""A scripted expert for the subtask envs: it tracks the episode's reference path zeta with the
RL action space (base: turn in place / drive along the differential-drive edges of zeta; torso
and arm: joint deltas towards the next arm waypoint), then runs a scripted phase per subtask:

* Pick: open the gripper on the way in, close it at the goal, retract the arm back along zeta;
* Place: release at the goal, retract;
* Open / Close: grasp the handle, then move it along its joint's path (the drawer's axis, the
  door's arc about the hinge) a few centimetres ahead per step with position-only arm IK, the
  base driving along with the handle's motion; release and retract;
* Navigate: stop at the end of zeta (a pose of G_r) with the arm at rest.

It proves that the success conditions can be reached and gives learning an upper reference.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from mpahrl.robot.fetch_spec import ACTION_LAYOUT, ARM_JOINTS, TORSO_JOINT

ARM_STEP, BODY_STEP = 0.1, 0.1
"""Largest joint delta per control step of the arm and body controllers (rad / m)."""
V_MAX, W_MAX = 1.0, 3.14


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class ScriptedExpert:
    """``act(env) -> (13,) action`` for one cpu env; call ``reset(env)`` after every env reset."""

    def __init__(self, spec) -> None:
        from mpahrl.ik.arm_kinematics import ArmChain

        self.spec = spec
        self.arm_i = spec.indices(ARM_JOINTS)
        self.torso_i = spec.index(TORSO_JOINT)
        self.chain = ArmChain(spec)

    def reset(self, env) -> None:
        u = env.unwrapped
        self.path = u._reference_path(int(u._spawn_index[0]))
        if self.path is None:
            raise RuntimeError("the episode has no reference path; the expert tracks zeta")
        wp = self.path.waypoints
        moving = np.flatnonzero(np.any(np.abs(np.diff(wp[:, :3], axis=0)) > 1e-9, axis=1))
        n_base = int(moving[-1]) + 2 if len(moving) else 1
        base = wp[:n_base, :3]
        # turns in place are implied by driving to the next position: keep the positions and the final yaw
        keep = [0] + [i for i in range(1, len(base)) if np.hypot(*(base[i, :2] - base[i - 1, :2])) > 1e-6 or i == len(base) - 1]
        self.base_wp = base[keep]
        cols = np.r_[self.torso_i, self.arm_i]
        self.rest_arm = self.path.start[cols]  # torso + arm at the start (the rest pose)
        arm = self.path.densify(0.08).waypoints[:, cols]
        arm = arm[np.any(np.abs(arm - wp[n_base - 1, cols]) > 1e-9, axis=1) | (np.arange(len(arm)) == len(arm) - 1)]
        # stop tracking zeta's arm part 10 cm short of the target, then approach along the
        # gripper axis (pre-grasp, grasp) so that the fingers do not push the object over
        p, R = self.chain.forward(arm)
        a_goal = R[-1, :, 0]
        near = np.flatnonzero(np.linalg.norm(p - p[-1], axis=1) < 0.10)
        cut = int(near[0]) if len(near) else len(arm) - 1
        self.arm_wp = arm[: max(cut, 1)] if u.sub.type != "navigate" else arm
        self.approach_axis = a_goal
        self.bi, self.ai = 1, 0
        self.phase, self.count = "base", 0
        self.sub = u.sub.type
        self.grip = -1.0 if u.sub.held_object else 1.0
        self.push_start = None

    # --- primitives ---------------------------------------------------------------------------
    def _base_action(self, q: np.ndarray) -> tuple[np.ndarray, bool]:
        """(v, w) normalised towards the current base waypoint; True when the last is reached.

        Drive to the waypoint's position along the line to it (forwards or backwards, whichever
        needs the smaller turn; turn in place first when far off), then turn to its yaw. On
        zeta's differential-drive edges this is exactly the planned motion."""
        if self.bi >= len(self.base_wp):
            return np.zeros(2), True
        tgt = self.base_wp[self.bi]
        x, y, yaw = q[:3]
        d = tgt[:2] - np.array([x, y])
        dist = float(np.hypot(*d))
        last = self.bi == len(self.base_wp) - 1
        if dist > (0.01 if last else 0.025):
            heading = math.atan2(d[1], d[0])
            e_f, e_b = _wrap(heading - yaw), _wrap(heading + math.pi - yaw)
            sign, e = (1.0, e_f) if abs(e_f) <= abs(e_b) else (-1.0, e_b)
            if abs(e) > 0.5:
                return np.array([0.0, np.clip(4.0 * e, -W_MAX, W_MAX) / W_MAX]), False
            v = sign * min(3.0 * dist, 1.0) * math.cos(e)
            return np.array([v / V_MAX, np.clip(4.0 * e, -W_MAX, W_MAX) / W_MAX]), False
        e = _wrap(tgt[2] - yaw)
        if abs(e) > (0.01 if last else 0.03):
            return np.array([0.0, np.clip(4.0 * e, -W_MAX, W_MAX) / W_MAX]), False
        self.bi += 1
        return self._base_action(q)

    def _joint_action(self, q: np.ndarray, target: np.ndarray) -> np.ndarray:
        a = np.zeros(ACTION_LAYOUT.dim)
        # gain 2: the delta controllers aim at qpos + delta, so gravity leaves an offset at gain 1
        a[ACTION_LAYOUT.arm] = np.clip(2.0 * (target[1:] - q[self.arm_i]) / ARM_STEP, -1, 1)
        a[ACTION_LAYOUT.body.stop - 1] = np.clip(2.0 * (target[0] - q[self.torso_i]) / BODY_STEP, -1, 1)
        return a

    def _arm_reached(self, q: np.ndarray, target: np.ndarray, tol: float = 0.03) -> bool:
        return float(np.max(np.abs(np.r_[q[self.torso_i], q[self.arm_i]] - target))) < tol

    # --- policy -------------------------------------------------------------------------------
    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        q = u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        a = np.zeros(ACTION_LAYOUT.dim)
        g = ACTION_LAYOUT.gripper.start
        if self.phase == "base":
            a[ACTION_LAYOUT.base], done = self._base_action(q)
            if done:
                self.phase = "arm" if self.sub != "navigate" else "hold"
        elif self.phase == "arm":
            tgt = self.arm_wp[min(self.ai, len(self.arm_wp) - 1)]
            a = self._joint_action(q, tgt)
            self.count += 1
            last = self.ai >= len(self.arm_wp) - 1
            if self._arm_reached(q, tgt, 0.015 if last else 0.04) or self.count > (15 if last else 6):
                self.ai, self.count = self.ai + 1, 0  # stalled (contact, limits): go on
                if self.ai >= len(self.arm_wp):
                    self.phase, self.count = "pre", 0
                    self.aligned = self._corrected(env, q, back=0.07)
        elif self.phase in ("pre", "align"):  # the base stops ~2 cm off zeta's end: fix the TCP with the arm
            a = self._joint_action(q, self.aligned)
            self.count += 1
            if self._arm_reached(q, self.aligned, 0.01) or self.count > 12:
                if self.phase == "pre":
                    self.phase, self.count = "align", 0
                    self.pre_q = self.aligned
                    self.aligned = self._corrected(env, q, back=0.015)  # keep the palm off the object
                else:
                    self.phase, self.count = "grip", 0
                    self.arm_wp = np.concatenate([self.arm_wp, self.aligned[None]])
        elif self.phase == "grip":
            a = self._joint_action(q, self.arm_wp[-1])
            self.grip = 1.0 if self.sub == "place" else -1.0
            self.count += 1
            if self.count >= 10:
                self.phase, self.count = ("push" if self.sub in ("open", "close") else ("release" if self.sub == "place" else "lift")), 0
                self.push_start = q[:3].copy()
                self.ai = len(self.arm_wp) - 1
        elif self.phase == "push":  # move the handle along its joint's path: arm IK per step, base along
            u = env.unwrapped
            q_art = float(u.art.get_qpos()[0, 0])
            done = q_art > u.art_target + 0.02 if self.sub == "open" else q_art < u.art_target
            lead = self._handle_lead(env, +1.0 if self.sub == "open" else -1.0,
                                     0.03 if self.sub == "open" else (0.05 if q_art > 0.1 * u.art_range[1] else 0.10))
            a = self._joint_action(q, self._ik_to(env, q, lead))
            h = q[2]
            step = lead - u._handle_point()[0].cpu().numpy()
            a[ACTION_LAYOUT.base.start] = np.clip(4.0 * float(step[:2] @ np.array([math.cos(h), math.sin(h)])), -0.3, 0.3) / V_MAX
            self.count += 1
            if done or self.count > 120:
                self.phase, self.count = "release", 0
        elif self.phase == "release":
            self.grip = 1.0
            self.count += 1
            if self.count >= 6:
                self.phase, self.count = "lift", 0
                self.ai = len(self.arm_wp) - 1
                if self.sub in ("open", "close"):  # the handle has moved: back off along the gripper axis from here
                    u = env.unwrapped
                    T = u.agent.tcp.pose.to_transformation_matrix()[0].cpu().numpy()
                    self.pre_q = self._ik_to(env, q, T[:3, 3] - 0.10 * T[:3, 0])
        elif self.phase == "lift":  # back out along the gripper axis before retracting along zeta
            a = self._joint_action(q, self.pre_q)
            self.count += 1
            if self._arm_reached(q, self.pre_q, 0.02) or self.count > 12:
                self.phase, self.count = "retract", 0
                self.ai = len(self.arm_wp) - 2  # the last entry is the grasp itself
        elif self.phase == "retract":  # back along zeta's arm waypoints; after a handle, straight to rest
            tgt = self.rest_arm if self.sub in ("open", "close") else self.arm_wp[max(self.ai, 0)]
            a = self._joint_action(q, tgt)
            self.count += 1
            if self._arm_reached(q, tgt, 0.04) or self.count > 10:
                self.ai, self.count = self.ai - 1, 0
                if self.ai < 0 or self.sub in ("open", "close"):
                    self.phase = "hold"
        if self.phase == "hold":  # full speed back to rest, gently at the end (static needs |qvel| <= 0.2)
            far = not self._arm_reached(q, self.rest_arm, 0.05)
            a = self._joint_action(q, self.rest_arm) * (1.0 if far else 0.5)
        a[g] = self.grip
        return torch.as_tensor(a, dtype=torch.float32)

    def _handle_lead(self, env, direction: float, lead: float = 0.03) -> np.ndarray:
        """Where the handle should be a little further along its joint's path (world)."""
        u = env.unwrapped
        H = u._handle_point()[0].cpu().numpy()
        fix = u.ctx.layout.fixture(u.art_name)
        j = fix.links[0].joint
        axis = fix.to_world(np.asarray(j.axis, dtype=np.float64)) - fix.to_world(np.zeros(3))
        if j.type == "prismatic":
            return H + direction * lead * axis
        hinge = fix.to_world(np.asarray(j.origin, dtype=np.float64))
        r = H - hinge
        dth = direction * lead / max(float(np.hypot(r[0], r[1])), 0.1) * np.sign(axis[2])
        c, s_ = math.cos(dth), math.sin(dth)
        return hinge + np.array([c * r[0] - s_ * r[1], s_ * r[0] + c * r[1], r[2]])

    def _ik_to(self, env, q: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Torso + arm putting the TCP at world point ``goal`` from the current base (position-only DLS)."""
        u = env.unwrapped
        X = u.agent.base_link.pose.to_transformation_matrix()[0].cpu().numpy()
        return self._dls(np.r_[q[self.torso_i], q[self.arm_i]], X[:3, :3].T @ (goal - X[:3, 3]))

    def _dls(self, qa: np.ndarray, p_b: np.ndarray, iters: int = 30) -> np.ndarray:
        qa = qa[None].astype(np.float64)
        lo = np.where(np.isfinite(self.chain.lower), self.chain.lower, -np.inf)
        hi = np.where(np.isfinite(self.chain.upper), self.chain.upper, np.inf)
        for _ in range(iters):
            p, _, J = self.chain.forward(qa, with_jacobian=True)
            e = p_b - p[0]
            if np.linalg.norm(e) < 1e-3:
                break
            Jp = J[0, :3]
            qa = np.clip(qa + (Jp.T @ np.linalg.solve(Jp @ Jp.T + 0.05**2 * np.eye(3), e))[None], lo, hi)
        return qa[0]

    def _corrected(self, env, q: np.ndarray, back: float = 0.0) -> np.ndarray:
        """Torso + arm that put the TCP on the target point from where the base actually is
        (position-only damped least squares on the arm chain, from the current configuration)."""
        u = env.unwrapped
        if u.sub.type == "place":
            goal = u.goal_position()[0].cpu().numpy() + (u.agent.tcp.pose.p[0] - u.obj.pose.p[0]).cpu().numpy()
        elif u.sub.type in ("open", "close"):
            goal = u._handle_point()[0].cpu().numpy()
        else:
            goal = u.obj.pose.p[0].cpu().numpy()
        R_WB = u.agent.base_link.pose.to_transformation_matrix()[0, :3, :3].cpu().numpy()
        return self._ik_to(env, q, goal - back * (R_WB @ self.approach_axis))


def run_expert(env, seed: int, max_steps: int | None = None) -> dict:
    """One episode of the expert; returns success_once, success_at_end, steps and the phase reached."""
    env.reset(seed=seed)
    from mpahrl.robot.fetch_spec import load_fetch_spec

    ex = ScriptedExpert(load_fetch_spec())
    ex.reset(env)
    horizon = max_steps or env.spec.max_episode_steps or 200
    success_once, info = False, {}
    for t in range(horizon):
        _, _, term, trunc, info = env.step(ex.act(env))
        success_once |= bool(info["success"][0])
        if bool(trunc[0]):
            break
    return {"success_once": success_once, "success_at_end": bool(info["success"][0]), "steps": t + 1, "phase": ex.phase,
            "fail": bool(info["fail"][0]), "grasped": bool(info["grasped"][0])}
