"""The scripted expert: tracks the episode's reference path zeta with the RL action space, then
runs its subtask's script (see ``Phase``):

* Pick: open the gripper on the way in, close it at the goal, retract the arm back along zeta;
* Place: release at the goal, rise off the object, retract;
* Open / Close: grasp the handle bar, move the handle link along its joint's path with pose IK
  that holds the grasp, the base keeping the handle where it was at the grasp; when opening,
  fingers that slip off grasp again, or, on a door already ajar, go around its free edge as a
  fist and push its inner face; release and retract;
* Navigate: stop at the end of zeta (a pose of G_r) with the arm at rest (an arm left out by a
  failed manipulation is first brought to rest).

It proves that the success conditions can be reached and gives learning an upper reference. It
reads the env only through ``env.unwrapped.view()`` (sims.envs.subtask_view).
"""

from __future__ import annotations

import numpy as np
import torch

from mpahrl.ik.arm_kinematics import ArmChain
from mpahrl.ik.pose_ik import PoseIK
from mpahrl.robot.fetch_spec import ACTION_LAYOUT, ARM_JOINTS, TORSO_JOINT
from mpahrl.geometry import wrap_angle
from sims.policies.expert.grasp import PLACE_LIFT, SERVO_STEP, object_grasp_pose, object_stand_offs, servo_step
from sims.policies.expert.handle import OPEN_LEAD, PRE_STEPS, SHUT_STEPS, SWEEP_MIN_OPEN, HandleScript
from sims.policies.expert.phases import ExpertPlan, ExpertState, Phase
from sims.policies.expert.tracking import (
    ARM_EARLY_DIST,
    ARM_EARLY_YAW,
    ARM_LOOKAHEAD,
    JointServo,
    base_action,
    base_waypoints,
    track_yaw,
)


class ScriptedExpert:
    """A ``Policy`` (sims.policies) for one cpu env: ``reset(env)`` after every env reset (and, in
    a chain, every subtask start), then ``act(obs, env) -> (13,) action``."""

    def __init__(self, spec) -> None:
        self.spec = spec
        self.cols = np.r_[spec.index(TORSO_JOINT), spec.indices(ARM_JOINTS)]
        self.chain = ArmChain(spec)
        self.ik = PoseIK(self.chain)
        self.joints = JointServo(self.cols)
        self.handlers = {
            Phase.STOW: self._stow,
            Phase.BASE: self._base,
            Phase.ARM: self._arm,
            Phase.PRE: self._approach,
            Phase.ALIGN: self._approach,
            Phase.GRIP: self._grip,
            Phase.PUSH: self._push,
            Phase.AROUND: self._around,
            Phase.RELEASE: self._release,
            Phase.LIFT: self._lift,
            Phase.RETRACT: self._retract,
        }

    @property
    def phase(self) -> Phase:
        return self.st.phase

    def reset(self, env) -> None:
        v = self.view = env.unwrapped.view()
        path = v.reference_path()
        if path is None:
            raise RuntimeError("the episode has no reference path; the expert tracks zeta")
        wp = path.waypoints
        base_wp, carry, n_base = base_waypoints(wp)
        rest_arm = self.spec.rest_qpos[self.cols]  # zeta may start elsewhere in a chain
        arm = path.densify(0.08).waypoints[:, self.cols]
        arm = arm[
            np.any(np.abs(arm - wp[n_base - 1, self.cols]) > 1e-9, axis=1) | (np.arange(len(arm)) == len(arm) - 1)
        ]
        # stop tracking zeta's arm 10 cm short of the target, then approach along the gripper
        # axis (pre-grasp, grasp) so that the fingers do not push the object over
        p, R = self.chain.forward(arm)
        near = np.flatnonzero(np.linalg.norm(p - p[-1], axis=1) < 0.10)
        cut = int(near[0]) if len(near) else len(arm) - 1
        pre_back, align_back, obj = object_stand_offs(v, R[-1])
        self.plan = ExpertPlan(
            base_wp=base_wp,
            base_carry=carry,
            arm_wp=arm[: max(cut, 1)] if v.kind != "navigate" else arm,
            approach_R=R[-1],
            zeta_end=arm[-1].copy() if v.kind in ("pick", "place") else None,
            rest_arm=rest_arm,
            drive_arm=wp[0, self.cols],
            pre_back=pre_back,
            align_back=align_back,
            grasp_obj=obj,
        )
        q0 = v.qpos()
        phase = Phase.BASE
        if v.kind == "navigate" and not self.joints.reached(q0, rest_arm, 0.05):
            if np.allclose(self.plan.drive_arm, rest_arm, atol=1e-6):
                phase = Phase.STOW  # a retry after a failed manipulation: the arm to rest before driving
            # else zeta drives with the arm as it is (at rest it would be in the furniture): stowed on arrival
        self.st = ExpertState(
            phase=phase,
            yaw_seen=float(q0[2]),
            yaw_u=float(base_wp[0, 2] + wrap_angle(q0[2] - base_wp[0, 2])),
            grip=-1.0 if v.holds_object else 1.0,
        )
        self.handle = HandleScript(v, self.plan, self.ik, self.cols) if v.kind in ("open", "close") else None

    # --- policy --------------------------------------------------------------------------------
    def act(self, obs, env) -> torch.Tensor:
        st, kind = self.st, self.view.kind
        if st.phase != st.e_phase:  # integral action is per phase; a handle's grip holds the align's pose with it
            if not (kind == "open" and st.e_phase == Phase.ALIGN and st.phase == Phase.GRIP):
                st.e_sum = np.zeros(len(self.cols))
            st.e_phase = st.phase
        q = self.view.qpos()
        track_yaw(st, q)
        handler = self.handlers.get(st.phase)
        a = handler(q) if handler is not None else np.zeros(ACTION_LAYOUT.dim)
        if st.phase == Phase.HOLD:  # full speed back to rest, gently at the end (static needs |qvel| <= 0.2)
            far = not self.joints.reached(q, self.plan.rest_arm, 0.05)
            a = self.joints.action(st, q, self.plan.rest_arm) * (1.0 if far else 0.5)
        a[ACTION_LAYOUT.gripper.start] = st.grip
        return torch.as_tensor(a, dtype=torch.float32)

    def _to(self, q: np.ndarray, target: np.ndarray, precise: bool = False) -> np.ndarray:
        return self.joints.action(self.st, q, target, precise)

    def _stow(self, q: np.ndarray) -> np.ndarray:
        st = self.st
        a = self._to(q, self.plan.rest_arm)
        st.count += 1
        if self.joints.reached(q, self.plan.rest_arm, 0.03) or st.count > 60:
            st.phase, st.count = Phase.BASE, 0
        return a

    def _base(self, q: np.ndarray) -> np.ndarray:
        """The arm as zeta drives it (the episode may start with it perturbed); for a Close, on
        the last ARM_EARLY_DIST of the drive, already along zeta's arm waypoints (see
        ``_arm_early``)."""
        st = self.st
        a = self._arm_pursuit(q) if self._arm_early(q) else self._to(q, self.plan.drive_arm)
        a[ACTION_LAYOUT.base], done = base_action(self.plan.base_wp, self.plan.base_carry, st, q)
        if done:
            st.phase, st.count = (Phase.ARM if self.view.kind != "navigate" else Phase.HOLD), 0
        return a

    def _arm_early(self, q: np.ndarray) -> bool:
        """Whether the arm may leave zeta's driving shape before the base stops: Close only (a
        fridge door's 200 steps hold ~40 steps of arm out, 30-60 of push and ~40 back to rest
        besides a drive of up to 100 round the open door; an Open's grasp came out different
        and one more fridge Open in 20 failed), once the base is on its last waypoint within
        ARM_EARLY_DIST and ARM_EARLY_YAW of it, where zeta's arm motion starts from nearly the
        same base pose."""
        st, wp = self.st, self.plan.base_wp
        if self.view.kind != "close" or st.bi < len(wp) - 1:
            return False
        tgt = wp[-1]
        return float(np.hypot(*(tgt[:2] - q[:2]))) < ARM_EARLY_DIST and abs(tgt[2] - st.yaw_u) < ARM_EARLY_YAW

    def _arm_pursuit(self, q: np.ndarray) -> np.ndarray:
        """Pursue the furthest arm waypoint within ARM_LOOKAHEAD of the joints (``st.ai``)."""
        st, wps = self.st, self.plan.arm_wp
        cur, n = self.joints.arm(q), len(wps)
        while st.ai < n - 1 and float(np.max(np.abs(wps[st.ai + 1] - cur))) <= ARM_LOOKAHEAD:
            st.ai, st.count = st.ai + 1, 0
        return self._to(q, wps[st.ai])

    def _arm(self, q: np.ndarray) -> np.ndarray:
        """Pursue zeta's arm waypoints to the last, then the approach."""
        st, wps = self.st, self.plan.arm_wp
        a = self._arm_pursuit(q)
        tgt, n = wps[st.ai], len(wps)
        st.count += 1
        last = st.ai >= n - 1
        if last and (self.joints.reached(q, tgt, 0.015) or st.count > 15):
            st.phase, st.count = Phase.PRE, 0
        elif not last and st.count > 8:  # stalled (contact, limits): go on
            st.ai, st.count = st.ai + 1, 0
        return a

    def _grasp_pose(self, back: float) -> np.ndarray:
        if self.handle is not None:
            return self.handle.grasp_pose(self.st, back)
        return object_grasp_pose(self.view, self.plan.approach_R, self.plan.grasp_obj, back)

    def _servo(self, q: np.ndarray, G: np.ndarray, T_tcp: np.ndarray, slow_in: bool = False) -> np.ndarray:
        return servo_step(self.ik, self.view.base_pose(), q[self.cols], G, T_tcp, self.plan.zeta_end, slow_in)

    def _approach(self, q: np.ndarray) -> np.ndarray:
        """Pre-grasp, then grasp: the base stops ~2 cm off zeta's end, so the TCP is servoed onto
        the target from where the base stands."""
        st, kind, plan = self.st, self.view.kind, self.plan
        pre = st.phase == Phase.PRE
        back = plan.pre_back if pre else plan.align_back
        G = self._grasp_pose(back)
        S = G
        T_tcp = self.view.tcp_pose()
        p = T_tcp[:3, 3]
        if pre:  # below the stand-off (zeta's arm ends ~10 cm off, maybe low): back off first
            h = float((G[:3, 3] + back * G[:3, 0] - p) @ G[:3, 0])  # the TCP's stand-off from the target
            if h < back - 0.01:
                S = G.copy()
                S[:3, 3] = p - (back - h) * G[:3, 0]
        # integral action only for the last servo step: while the target still moves 2 cm a step
        # it would wind up and overshoot (a placed apple arrived at 0.6 m/s and rolled off)
        slow_in = kind == "pick" and not pre  # onto the object: arrive slowly, not past it into the palm
        a = self._to(q, self._servo(q, S, T_tcp, slow_in), precise=float(np.linalg.norm(S[:3, 3] - p)) <= SERVO_STEP)
        st.count += 1
        d = G[:3, 3] - p
        if kind in ("open", "close"):  # G's z is the bar: an offset along it still grasps the bar
            d = d - (d @ G[:3, 2]) * G[:3, 2]
        off = float(np.linalg.norm(d))
        # closing pushes with open fingers: the bar between them is enough
        tol = 0.02 if kind == "close" else 0.008
        # opening: the grasp across the bar may be turned far from zeta's end; align only once turned
        handle = kind == "open" and pre
        turned = not handle or self.handle.turned_onto(G, T_tcp)
        if (off < tol and turned) or st.count > (PRE_STEPS if handle else 15):
            if pre and kind == "close":  # push at once, the open fingers around the bar
                self.handle.start_push(st, q, self._grasp_pose(0.015))
            elif pre:
                st.phase, st.count = Phase.ALIGN, 0
                st.pre_q = self.ik.solve(self.view.base_pose(), q[self.cols], G)
            else:
                st.phase, st.count = Phase.GRIP, 0
                plan.arm_wp = np.concatenate([plan.arm_wp, self.ik.solve(self.view.base_pose(), q[self.cols], G)[None]])
        return a

    def _grip(self, q: np.ndarray) -> np.ndarray:
        """Close the fingers (Pick, Open), open them (Place)."""
        st, kind = self.st, self.view.kind
        a = self._to(q, self.plan.arm_wp[-1], precise=kind == "open")
        st.grip = 1.0 if kind == "place" else -1.0
        st.count += 1
        # a handle held by both fingers for a few steps is grasped (Pick and Place wait the full 10)
        if st.count >= 10 or (kind == "open" and st.count >= 5 and self.view.grasped()):
            if kind == "open":
                self.handle.start_push(st, q, self.view.tcp_pose())
            else:
                st.phase, st.count = (Phase.RELEASE if kind == "place" else Phase.LIFT), 0
        return a

    def _push(self, q: np.ndarray) -> np.ndarray:
        """Move the handle along its joint's path, holding the grasp: pose IK per step."""
        st, kind, h, v = self.st, self.view.kind, self.handle, self.view
        q_art = v.joint_position()
        if kind == "open":
            done, lead = q_art > v.joint_target + 0.02, OPEN_LEAD
        else:  # shut and at rest for a few steps: a door still swinging bounces off its stop
            # (released at the turn of a bounce, a fridge door swung back open to 0.047 rad)
            st.shut = st.shut + 1 if q_art < v.joint_target and abs(v.joint_velocity()) < 0.05 else 0
            done = st.shut >= SHUT_STEPS
            lead = 0.10 if q_art > 0.08 * (v.joint_range[1] - v.joint_range[0]) else 0.04
            if not h.revolute:  # a drawer slows onto its stop (a quarter of what is left, >= 1 cm):
                # hitting it fast, the base's momentum pushed an oblique gripper up over the bar,
                # which then dragged the drawer open on the way back to rest
                lead = float(np.clip(0.25 * (q_art - v.joint_target), 0.01, lead))
            lead *= h.followable_share(q)
        M = h.joint_motion(+1.0 if kind == "open" else -1.0, lead)
        T_goal = M @ v.handle_link_pose() @ st.grasp_in_link  # the TCP where the grasp will be
        # a door turns the handle about its bar: that rotation may lag (a drawer's does not turn);
        # integral action: a door's friction holds the fingers back on the bar, and a proportional
        # command a few centimetres ahead stalls short of it (a fridge door at 1.3 rad)
        qs = self.ik.solve(v.base_pose(), q[self.cols], T_goal, soft_axis=h.bar_axis() if h.revolute else None)
        a = self._to(q, qs, precise=kind == "open")
        a[ACTION_LAYOUT.base] = h.follow(st, q)
        st.count += 1
        if kind == "open" and not st.sweeping:  # closing and sweeping push: nothing to slip off
            st.slipped = 0 if v.grasped() else st.slipped + 1
        if done or st.count > 120:
            st.phase, st.count = (Phase.RETRACT if st.sweeping else Phase.RELEASE), 0
        elif kind == "open" and st.slipped >= 3 and h.revolute and q_art > SWEEP_MIN_OPEN:
            st.phase, st.count, st.sweep_i = Phase.AROUND, 0, 0  # ajar: push its inner face instead
        elif kind == "open" and st.slipped >= 3 and st.regrasps < 2:  # slipped off: grasp again
            st.regrasps += 1
            st.handle_a_base = None  # the next attempt chooses its approach from where the robot is then
            st.grip, st.phase, st.count = 1.0, Phase.PRE, 0
        return a

    def _around(self, q: np.ndarray) -> np.ndarray:
        """A fist around the door's free edge onto its inner face (HandleScript.sweep_waypoints)."""
        st, h, v = self.st, self.handle, self.view
        W = h.sweep_waypoints()
        T_tcp = v.tcp_pose()
        p = T_tcp[:3, 3]
        a = self._to(q, self._servo(q, W[st.sweep_i], T_tcp))
        a[ACTION_LAYOUT.base] = h.follow(st, q)
        st.count += 1
        if v.joint_position() > v.joint_target + 0.02:  # the fist swept it open on the way
            st.phase, st.count = Phase.RETRACT, 0  # a fist holds nothing: straight back to rest
        elif float(np.linalg.norm(W[st.sweep_i][:3, 3] - p)) < 0.015 or st.count > 15:
            st.sweep_i, st.count = st.sweep_i + 1, 0
            if st.sweep_i == len(W):
                h.start_push(st, q, W[-1])
                st.sweeping = True
        return a

    def _release(self, q: np.ndarray) -> np.ndarray:
        """Open the fingers (Close pushed with them open: one still step)."""
        st, kind, v = self.st, self.view.kind, self.view
        st.grip = 1.0
        st.count += 1
        if st.count >= (1 if kind == "close" else 6):
            st.phase, st.count = Phase.LIFT, 0
            if kind in ("open", "close"):  # the handle has moved: back off along the gripper axis from here,
                T = v.tcp_pose()  # on a straight line with the orientation held (a twist hooks the bar)
                # open fingers clear the bar sooner; a drawer's Close backs off until the fingertips
                # clear the bar, in one joint-space move (the servo's 2 cm steps, cut after 6 steps,
                # left them behind it, and the retract hooked the bar and pulled the drawer open)
                drawer = kind == "close" and not self.handle.revolute
                T[:3, 3] -= (0.10 if kind == "open" else 0.08 if drawer else 0.05) * T[:3, 0]
                st.lift_T = T
                st.lift_q = self.ik.solve(v.base_pose(), q[self.cols], T) if drawer else None
            if kind == "place":  # up and off the placed object first: zeta's arm part was planned
                T = v.tcp_pose()  # with it held, so the way back along it can sweep through it
                T[:3, 3] += PLACE_LIFT[0] * np.array([0.0, 0.0, 1.0]) - PLACE_LIFT[1] * T[:3, 0]
                st.lift_T = T
        return np.zeros(ACTION_LAYOUT.dim)

    def _lift(self, q: np.ndarray) -> np.ndarray:
        """Back out along the gripper axis before retracting along zeta."""
        st, kind = self.st, self.view.kind
        if st.lift_T is not None:
            T_tcp = self.view.tcp_pose()
            p = T_tcp[:3, 3]
            step_q = st.lift_q if st.lift_q is not None else self._servo(q, st.lift_T, T_tcp)
            a = self._to(q, step_q)
            reached = float(np.linalg.norm(st.lift_T[:3, 3] - p)) < 0.01
        else:
            a = self._to(q, st.pre_q)
            reached = self.joints.reached(q, st.pre_q, 0.02)
        st.count += 1
        if reached or st.count > (15 if st.lift_q is not None else 6 if kind == "close" else 12):
            st.phase, st.count = Phase.RETRACT, 0
            st.ai = len(self.plan.arm_wp) - 2  # the last entry is the grasp itself
        return a

    def _retract(self, q: np.ndarray) -> np.ndarray:
        """After a handle: straight to rest. After Pick / Place: back along zeta's arm waypoints,
        pursued as on the way in."""
        st, rest = self.st, self.plan.rest_arm
        if self.handle is not None:
            a = self._to(q, rest)
            st.count += 1
            if self.joints.reached(q, rest, 0.04) or st.count > 10:
                st.phase = Phase.HOLD
            return a
        wps, cur = self.plan.arm_wp, self.joints.arm(q)
        while st.ai > 0 and float(np.max(np.abs(wps[st.ai - 1] - cur))) <= ARM_LOOKAHEAD:
            st.ai, st.count = st.ai - 1, 0
        tgt = wps[max(st.ai, 0)]
        a = self._to(q, tgt)
        st.count += 1
        if st.ai <= 0 and self.joints.reached(q, tgt, 0.04):
            st.phase = Phase.HOLD
        elif st.count > 8:  # stalled (contact, limits): go on
            st.ai, st.count = st.ai - 1, 0
            if st.ai < 0:
                st.phase = Phase.HOLD
        return a


def run_expert(env, seed: int, max_steps: int | None = None) -> dict:
    """One episode of the expert; returns success_once, success_at_end, steps and the phase reached."""
    from mpahrl.robot.fetch_spec import load_fetch_spec
    from sims.policies import run_episode

    ex = ScriptedExpert(load_fetch_spec())
    r = run_episode(env, ex, seed, max_steps=max_steps)
    return {
        "success_once": r.success_once,
        "success_at_end": r.success_at_end,
        "steps": r.steps,
        "phase": ex.phase.value,
        "fail": r.fail,
        "grasped": bool(r.info["grasped"][0]),
        "return": r.ret,
    }
