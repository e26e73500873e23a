"""A scripted expert for the subtask envs: it tracks the episode's reference path zeta with the
RL action space (base: turn in place / drive along the differential-drive edges of zeta; torso
and arm: joint deltas pursuing zeta's arm waypoints), then runs a scripted phase per subtask:

* Pick: open the gripper on the way in, close it at the goal, retract the arm back along zeta;
* Place: release at the goal, rise off the object, retract;
* Open / Close: grasp the handle bar (a pose across the bar, from zeta's approach), then move the
  handle link along its joint's path (the drawer's axis, the door's arc about the hinge) a few
  centimetres ahead per step with pose IK that holds the grasp, the base keeping the handle
  where it was at the grasp (backing up, following, turning with a door); when opening, fingers
  that slip off grasp again, or, on a door already ajar, go around its free edge as a fist and
  push its inner face; release and retract;
* Navigate: stop at the end of zeta (a pose of G_r) with the arm at rest (an arm left out by a
  failed manipulation, as a chain's recovery hands it over, is first brought to rest).

It proves that the success conditions can be reached and gives learning an upper reference.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from mpahrl.robot.fetch_spec import ACTION_LAYOUT, ARM_JOINTS, TORSO_JOINT
from mpahrl.robot.joint_servo import servo_deltas
from mpahrl.geometry import wrap_angle

V_MAX, W_MAX = 1.0, 3.14
BASE_NEAR = 0.05
"""Within this distance (m) of a base waypoint the base stops turning towards it (see _base_action)."""
ARM_LOOKAHEAD = 0.2
"""Largest joint difference (rad, max over joints) from the arm to the waypoint it pursues."""
SERVO_STEP = 0.02
"""Largest TCP move (m) per control step in the pre-grasp and grasp approaches."""
ORBIT_TOL = math.radians(15.0)
"""Largest deviation of the base heading from perpendicular to the hinge direction for which
the base follows a door by orbiting its hinge (see _orbit_geometry)."""
WRIST_TO_TCP = 0.305
"""m from the wrist flex joint to the TCP (gripper_link) with the wrist straight (Fetch URDF)."""
SWEEP_MIN_OPEN = 0.3
"""rad: a door open this far whose handle slips out of the fingers is pushed open from its
inner face (see _sweep_waypoints) instead of grasped again."""
PLACE_LIFT = (0.08, 0.03)
"""m the TCP rises, and backs off along the approach, after releasing a placed object (measured
without it: the retract knocked the apple off its goal in 2 of 10 seeds)."""
SERVO_ROT_STEP = 0.2
"""Largest TCP rotation (rad) per control step in the same approaches."""
PRE_STEPS = 30
"""Most control steps of an Open's pre-grasp servo; it ends earlier once the TCP is on its pose
(position and PRE_ROT_TOL). A handle grasp may turn the gripper ~1.5 rad from zeta's end (the
other subtasks keep 15 steps and position only: their grasp is zeta's own orientation)."""
PRE_ROT_TOL = 0.1
"""rad: the pre-grasp orientation error below which the approach along the gripper axis starts."""
HANDLE_OBLIQUE_MAX = math.radians(10.0)
"""rad: the azimuth off the handle front's inward normal up to which a vertical bar is approached
where the arm reaches (see _handle_approach)."""
I_GAIN, I_SUM_MAX, I_BAND = 0.3, 0.1, 0.03
"""Integral action of precise joint moves (see _joint_action): gain per step, the bound of the
summed error (rad) per joint, and the error (rad, max over joints) below which it sums."""
NULL_GAIN = 0.2
"""Share of the way to the reference shape per IK iteration in the task's null space (_ik_pose)."""
PALM_MARGIN = 0.01
"""m: a Pick's TCP stops this much further back than the grasp's standoff (which leaves the palm
5 mm off the object): the palm touching a held object counts against the force limit for as
long as it is held, and the servo ends a few millimetres off its target."""


def _world(pose) -> np.ndarray:
    """4x4 world transform of a one-env ManiSkill pose."""
    return pose.to_transformation_matrix()[0].cpu().numpy().astype(np.float64)


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about unit ``axis`` by ``angle`` (Rodrigues)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of rotation matrix ``R``."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    th = math.acos(c)
    if th < 1e-6:
        return 0.5 * v
    if th > math.pi - 1e-4:  # near pi, (R + I) / 2 = a a^T: the axis from its largest column
        B = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(B)))
        return th * B[:, i] / math.sqrt(max(B[i, i], 1e-12))
    return th / (2.0 * math.sin(th)) * v


class ScriptedExpert:
    """A ``Policy`` (sims.policies) for one cpu env: ``reset(env)`` after every env reset, then
    ``act(obs, env) -> (13,) action``."""

    def __init__(self, spec) -> None:
        from mpahrl.ik.arm_kinematics import ArmChain

        self.spec = spec
        self.arm_i = spec.indices(ARM_JOINTS)
        self.torso_i = spec.index(TORSO_JOINT)
        self.chain = ArmChain(spec)
        self._lo = np.where(np.isfinite(self.chain.lower), self.chain.lower, -np.inf)
        self._hi = np.where(np.isfinite(self.chain.upper), self.chain.upper, np.inf)

    def reset(self, env) -> None:
        u = env.unwrapped
        self.path = u.reference_path(0)
        if self.path is None:
            raise RuntimeError("the episode has no reference path; the expert tracks zeta")
        wp = self.path.waypoints
        moving = np.flatnonzero(np.any(np.abs(np.diff(wp[:, :3], axis=0)) > 1e-9, axis=1))
        n_base = int(moving[-1]) + 2 if len(moving) else 1
        base = wp[:n_base, :3]
        # turns in place are implied by driving to the next position: keep the positions and the final yaw
        keep = [0] + [
            i for i in range(1, len(base)) if np.hypot(*(base[i, :2] - base[i - 1, :2])) > 1e-6 or i == len(base) - 1
        ]
        self.base_wp = base[keep]  # the yaw of a drive's end is its heading (zeta keeps yaw continuous)
        # zeta's yaw is continuous (unwrapped): the planner picks the turn direction and the drive
        # direction that clear the furniture, not always the smallest turn. The base's yaw is
        # followed unwrapped too (see _track_yaw), so a turn is steered by what is left of it.
        # distance the base may carry its speed past each waypoint: the next edge's length where
        # the path bends by less than 0.5 rad there, 0 at a sharp bend or a cusp (stop and turn)
        seg = np.diff(self.base_wp[:, :2], axis=0)
        self.base_carry = np.zeros(len(self.base_wp))
        for i in range(1, len(seg)):
            n0, n1 = np.linalg.norm(seg[i - 1]), np.linalg.norm(seg[i])
            if n0 > 1e-6 and n1 > 1e-6 and float(seg[i - 1] @ seg[i]) / (n0 * n1) > math.cos(0.5):
                self.base_carry[i] = n1
        cols = np.r_[self.torso_i, self.arm_i]
        self.rest_arm = self.spec.rest_qpos[cols]  # torso + arm at rest (zeta may start elsewhere in a chain)
        arm = self.path.densify(0.08).waypoints[:, cols]
        arm = arm[np.any(np.abs(arm - wp[n_base - 1, cols]) > 1e-9, axis=1) | (np.arange(len(arm)) == len(arm) - 1)]
        # stop tracking zeta's arm part 10 cm short of the target, then approach along the
        # gripper axis (pre-grasp, grasp) so that the fingers do not push the object over
        p, R = self.chain.forward(arm)
        near = np.flatnonzero(np.linalg.norm(p - p[-1], axis=1) < 0.10)
        cut = int(near[0]) if len(near) else len(arm) - 1
        self.arm_wp = arm[: max(cut, 1)] if u.sub.type != "navigate" else arm
        self.approach_R = R[-1]  # zeta's final TCP orientation in the base frame (x: the approach)
        # the servo phases of Pick and Place keep the arm near zeta's final shape (see _ik_pose)
        self.zeta_end = arm[-1].copy() if u.sub.type in ("pick", "place") else None
        self.bi, self.ai = 1, 0
        self.phase, self.count = "base", 0
        q0 = u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        self._yaw_seen = float(q0[2])
        self.yaw_u = float(self.base_wp[0, 2] + wrap_angle(q0[2] - self.base_wp[0, 2]))
        zeta_arm = np.r_[wp[0, self.torso_i], wp[0, self.arm_i]]
        self.drive_arm = zeta_arm  # the torso + arm zeta's base stage was checked with
        if u.sub.type == "navigate" and not self._arm_reached(q0, self.rest_arm, 0.05):
            if np.allclose(zeta_arm, self.rest_arm, atol=1e-6):
                self.phase = "stow"  # a retry after a failed manipulation: the arm to rest before driving
            # else zeta drives with the arm as it is (at rest it would be in the furniture): stowed on arrival
        self._e_phase = None
        self.sub = u.sub.type
        self.grip = -1.0 if u.sub.held_object else 1.0
        self.regrasps = 0
        self.sweeping = False  # Open of a door: pushing its inner face, not pulling the handle
        self.orbit = False  # the base follows the door by orbiting its hinge (see _orbit_geometry)
        self.grasp_in_link = None  # the handle grasp in the handle link's frame, once made
        self.handle_a_base = None  # the handle grasp's approach in the base frame, chosen per attempt
        self.lift_T = None  # after a handle: the TCP pose to back off to (see the lift phase)
        self.lift_q = None  # Close: torso + arm at lift_T
        # pre-grasp stand-off: the finger pads reach ~3 cm past the TCP, so it stays clear of the
        # object's extent along the approach (a rolled-away apple is lost)
        self.pre_back = 0.07
        # grasp: the TCP this far before the target. The palm face is 3.2 cm behind the TCP and the
        # finger pads span +-3 cm about it: a picked object centred 2.5 cm ahead stays in the pads
        # and off the palm (palm contact counts against the force limit for as long as it is held)
        self.align_back = 0.025 if u.sub.type == "pick" else 0.015
        self.grasp_obj = None  # Pick: the object's spec (the TCP point follows it, see _grasp_target)
        if u.sub.type == "pick":
            from sims.scenes.grasp_points import grasped_by_rim
            from sims.scenes.layout import object_spec

            o = self.grasp_obj = object_spec(u.sub.target.target.ignore_bodies[0])
            top_down = abs(float(self.approach_R[2, 0])) > 0.7
            self.pre_back = max(0.07, (o.half_height if top_down else o.radius_xy) + 0.05)
            if grasped_by_rim(o):  # the target is already the pads' depth on the wall
                self.align_back = 0.0
        self._joint_type = u.ctx.layout.fixture(u.art_name).links[0].joint.type if u.art_name else None

    # --- primitives ---------------------------------------------------------------------------
    def _base_action(self, q: np.ndarray) -> tuple[np.ndarray, bool]:
        """(v, w) normalised towards the current base waypoint; True when the last is reached.

        Far from the waypoint: drive to its position along the line to it (forwards or
        backwards, turning in place first when far off, both as zeta does: near furniture the
        planner may have picked the longer turn), braking only where the path bends sharply. An
        intermediate waypoint is passed within ``BASE_NEAR``. Within ``BASE_NEAR`` of the last:
        no more turning towards the point (a few centimetres off, its bearing is arbitrary and
        chasing it makes the base circle): drive along the current heading to the point's
        projection while turning to the waypoint's yaw; the sideways rest is left to the arm (the
        pre-grasp phases put the TCP on the target from where the base stands). On zeta's
        differential-drive edges this is exactly the planned motion."""
        if self.bi >= len(self.base_wp):
            return np.zeros(2), True
        tgt = self.base_wp[self.bi]
        x, y, yaw = q[:3]
        d = tgt[:2] - np.array([x, y])
        dist = float(np.hypot(*d))
        last = self.bi == len(self.base_wp) - 1
        if not last and dist <= BASE_NEAR:  # an intermediate waypoint: pass it, its yaw is the next edge's business
            self.bi += 1
            return self._base_action(q)
        if dist > BASE_NEAR:
            heading = math.atan2(d[1], d[0])
            # forwards or backwards as zeta drives this edge (its end's yaw is the heading)
            sign = 1.0 if math.cos(heading - tgt[2]) >= 0.0 else -1.0
            e = wrap_angle(heading + (0.0 if sign > 0 else math.pi) - yaw)
            if abs(e) > 0.5:  # turn in place first, the way zeta turns
                return np.array([0.0, self._turn(self._planned_way(e, tgt[2] - self.yaw_u))]), False
            # no braking before a gentle bend; slower the further off the line (the forward
            # velocity lags its command by ~3 steps, so full speed while turning drifts off zeta)
            v = sign * min(3.0 * (dist + self.base_carry[self.bi]), 1.0) * math.cos(e) * (1.0 - abs(e))
            return np.array([v / V_MAX, self._turn(e)]), False
        along = float(d @ np.array([math.cos(yaw), math.sin(yaw)]))
        e = tgt[2] - self.yaw_u  # what is left of zeta's turn, whichever way it goes
        if abs(along) > 0.01 or abs(e) > 0.015:
            return np.array([np.clip(3.0 * along, -0.3, 0.3) / V_MAX, self._turn(e)]), False
        self.bi += 1
        return self._base_action(q)

    @staticmethod
    def _planned_way(e: float, remaining: float) -> float:
        """Heading error ``e`` (wrapped) as the turn zeta makes: ``e`` plus the whole turns that
        bring it nearest to ``remaining``, the rest of zeta's (unwrapped) turn from the base's
        unwrapped yaw. Zeta may turn the long way round (furniture); a base pushed past its
        heading is turned back, not sent round again."""
        return e + 2 * math.pi * round((remaining - e) / (2 * math.pi))

    def _track_yaw(self, q: np.ndarray) -> None:
        """The base's unwrapped yaw, from the wrapped joint reading of each step."""
        self.yaw_u += float(wrap_angle(q[2] - self._yaw_seen))
        self._yaw_seen = float(q[2])

    @staticmethod
    def _turn(e: float) -> float:
        """Normalised yaw rate for heading error ``e``: the base's rotation follows its command
        within a control step, so gain 8 removes ~40 % of the error per step without overshoot."""
        return float(np.clip(8.0 * e, -W_MAX, W_MAX) / W_MAX)

    def _joint_action(self, q: np.ndarray, target: np.ndarray, precise: bool = False) -> np.ndarray:
        """Torso + arm deltas towards ``target`` (torso first), scaled as one vector so that the
        joints move along the straight line to it (per-joint clipping would bend the motion off
        the planned path).

        The delta controllers aim at qpos + delta and gravity is not compensated, so a
        proportional command settles short of the target (measured: ~0.01 rad, 1-2 cm at the
        TCP, enough to close the fingers beside a 2 cm bar). ``precise`` adds integral action
        over the steps of the current phase, which removes that offset."""
        a = np.zeros(ACTION_LAYOUT.dim)
        e = np.r_[target[0] - q[self.torso_i], target[1:] - q[self.arm_i]]
        if precise and float(np.max(np.abs(e))) < I_BAND:  # near the target only: no wind-up while moving
            self._e_sum = np.clip(self._e_sum + e, -I_SUM_MAX, I_SUM_MAX)
        if precise:
            e = e + I_GAIN * self._e_sum
        step = np.r_[ACTION_LAYOUT.body_step, np.full(len(self.arm_i), ACTION_LAYOUT.arm_step)]
        u = servo_deltas(torch.from_numpy(e), torch.from_numpy(step)).numpy()
        a[ACTION_LAYOUT.body.stop - 1], a[ACTION_LAYOUT.arm] = u[0], u[1:]
        return a

    def _arm_reached(self, q: np.ndarray, target: np.ndarray, tol: float = 0.03) -> bool:
        return float(np.max(np.abs(np.r_[q[self.torso_i], q[self.arm_i]] - target))) < tol

    # --- policy -------------------------------------------------------------------------------
    def act(self, obs, env) -> torch.Tensor:
        u = env.unwrapped
        if self.phase != self._e_phase:  # integral action is per phase; a handle's grip holds the align's pose with it
            if not (self.sub == "open" and self._e_phase == "align" and self.phase == "grip"):
                self._e_sum = np.zeros(1 + len(self.arm_i))
            self._e_phase = self.phase
        q = u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        self._track_yaw(q)
        a = np.zeros(ACTION_LAYOUT.dim)
        g = ACTION_LAYOUT.gripper.start
        if self.phase == "stow":
            a = self._joint_action(q, self.rest_arm)
            self.count += 1
            if self._arm_reached(q, self.rest_arm, 0.03) or self.count > 60:
                self.phase, self.count = "base", 0
        elif self.phase == "base":  # the arm as zeta drives it (the episode may start with it perturbed)
            a = self._joint_action(q, self.drive_arm)
            a[ACTION_LAYOUT.base], done = self._base_action(q)
            if done:
                self.phase = "arm" if self.sub != "navigate" else "hold"
        elif self.phase == "arm":  # pursue the furthest arm waypoint within ARM_LOOKAHEAD of the joints
            cur = np.r_[q[self.torso_i], q[self.arm_i]]
            n = len(self.arm_wp)
            while self.ai < n - 1 and float(np.max(np.abs(self.arm_wp[self.ai + 1] - cur))) <= ARM_LOOKAHEAD:
                self.ai, self.count = self.ai + 1, 0
            tgt = self.arm_wp[self.ai]
            a = self._joint_action(q, tgt)
            self.count += 1
            last = self.ai >= n - 1
            if last and (self._arm_reached(q, tgt, 0.015) or self.count > 15):
                self.phase, self.count = "pre", 0
            elif not last and self.count > 8:  # stalled (contact, limits): go on
                self.ai, self.count = self.ai + 1, 0
        elif self.phase in ("pre", "align"):  # the base stops ~2 cm off zeta's end: servo the TCP onto the target
            back = self.pre_back if self.phase == "pre" else self.align_back
            G = self._grasp_target(env, back)
            S = G
            T_tcp = _world(u.agent.tcp.pose)
            p = T_tcp[:3, 3]
            if self.phase == "pre":  # below the stand-off (zeta's arm ends ~10 cm off, maybe low): back off first
                h = float((G[:3, 3] + back * G[:3, 0] - p) @ G[:3, 0])  # the TCP's stand-off from the target
                if h < back - 0.01:
                    S = G.copy()
                    S[:3, 3] = p - (back - h) * G[:3, 0]
            # integral action only for the last servo step: while the target still moves 2 cm a
            # step it would wind up and overshoot (measured: a placed apple arrived at 0.6 m/s and rolled off)
            a = self._joint_action(
                q, self._servo(env, q, S, T_tcp), precise=float(np.linalg.norm(S[:3, 3] - p)) <= SERVO_STEP
            )
            self.count += 1
            d = G[:3, 3] - p
            if self.sub in ("open", "close"):  # G's z is the bar: an offset along it still grasps the bar
                d = d - (d @ G[:3, 2]) * G[:3, 2]
            off = float(np.linalg.norm(d))
            # closing pushes with open fingers: the bar between them is enough (and the handle
            # moves away as soon as they touch it)
            tol = 0.02 if self.sub == "close" else 0.008
            # opening: the grasp across the bar may be turned far from zeta's end; align only once turned
            handle = self.sub == "open" and self.phase == "pre"
            turned = not handle or float(np.linalg.norm(_rotvec(G[:3, :3] @ T_tcp[:3, :3].T))) < PRE_ROT_TOL
            if (off < tol and turned) or self.count > (PRE_STEPS if handle else 15):
                if self.phase == "pre" and self.sub == "close":  # push at once, the open fingers around the bar
                    self._start_push(env, q, self._grasp_target(env, 0.015))
                elif self.phase == "pre":
                    self.phase, self.count = "align", 0
                    self.pre_q = self._ik_pose(env, q, G)
                else:
                    self.phase, self.count = "grip", 0
                    self.arm_wp = np.concatenate([self.arm_wp, self._ik_pose(env, q, G)[None]])
        elif self.phase == "grip":  # close the fingers (Pick, Open), open them (Place)
            a = self._joint_action(q, self.arm_wp[-1], precise=self.sub == "open")
            self.grip = 1.0 if self.sub == "place" else -1.0
            self.count += 1
            # a handle held by both fingers for a few steps is grasped (Pick and Place wait the full 10)
            if self.count >= 10 or (self.sub == "open" and self.count >= 5 and bool(u.grasped()[0])):
                if self.sub == "open":
                    self._start_push(env, q, _world(u.agent.tcp.pose))
                else:
                    self.phase, self.count = ("release" if self.sub == "place" else "lift"), 0
        elif self.phase == "push":  # move the handle along its joint's path, holding the grasp: pose IK per step
            q_art = float(u.art.get_qpos()[0, 0])
            if self.sub == "open":
                done, lead = q_art > u.art_target + 0.02, 0.03
            else:  # shut and at rest: a door still swinging bounces off its stop, so slow down near it
                done = q_art < u.art_target and abs(float(u.art.get_qvel()[0, 0])) < 0.05
                lead = 0.10 if q_art > 0.08 * (u.art_range[1] - u.art_range[0]) else 0.04
            M = self._joint_motion(env, +1.0 if self.sub == "open" else -1.0, lead)
            T_goal = M @ _world(u.handle_link.pose) @ self.grasp_in_link  # the TCP where the grasp will be
            # a door turns the handle about its bar: that rotation may lag (a drawer's handle does not turn)
            # integral action: a door's friction holds the fingers back on the bar, and a proportional
            # command a few centimetres ahead stalls short of it (measured: a fridge door at 1.3 rad)
            a = self._joint_action(
                q,
                self._ik_pose(env, q, T_goal, soft_axis=self._bar_axis(env) if self._revolute else None),
                precise=self.sub == "open",
            )
            a[ACTION_LAYOUT.base] = self._follow_handle(env, q)
            self.count += 1
            if self.sub == "open" and not self.sweeping:  # closing and sweeping push: nothing to slip off
                self.slipped = 0 if bool(u.grasped()[0]) else self.slipped + 1
            if done or self.count > 120:
                self.phase, self.count = ("retract" if self.sweeping else "release"), 0
            elif self.sub == "open" and self.slipped >= 3 and self._revolute and q_art > SWEEP_MIN_OPEN:
                self.phase, self.count, self.sweep_i = "around", 0, 0  # ajar: push its inner face instead
            elif self.sub == "open" and self.slipped >= 3 and self.regrasps < 2:  # slipped off: grasp again
                self.regrasps += 1
                self.handle_a_base = None  # the next attempt chooses its approach from where the robot is then
                self.grip, self.phase, self.count = 1.0, "pre", 0
        elif self.phase == "around":  # a fist around the door's free edge onto its inner face (see _sweep_waypoints)
            W = self._sweep_waypoints(env)
            T_tcp = _world(u.agent.tcp.pose)
            p = T_tcp[:3, 3]
            a = self._joint_action(q, self._servo(env, q, W[self.sweep_i], T_tcp))
            a[ACTION_LAYOUT.base] = self._follow_handle(env, q)
            self.count += 1
            if float(u.art.get_qpos()[0, 0]) > u.art_target + 0.02:  # the fist swept it open on the way
                self.phase, self.count = "retract", 0  # a fist holds nothing: straight back to rest
            elif float(np.linalg.norm(W[self.sweep_i][:3, 3] - p)) < 0.015 or self.count > 15:
                self.sweep_i, self.count = self.sweep_i + 1, 0
                if self.sweep_i == len(W):
                    self._start_push(env, q, W[-1])
                    self.sweeping = True
        elif self.phase == "release":  # open the fingers (Close pushed with them open: one still step)
            self.grip = 1.0
            self.count += 1
            if self.count >= (1 if self.sub == "close" else 6):
                self.phase, self.count = "lift", 0
                if self.sub in ("open", "close"):  # the handle has moved: back off along the gripper axis from here,
                    T = _world(u.agent.tcp.pose)  # on a straight line with the orientation held (a twist hooks the bar)
                    # open fingers clear the bar sooner; a drawer's Close backs off until the
                    # fingertips clear the bar, with one joint-space move (measured: the servo's
                    # 2 cm steps, cut after 6 steps, left them behind it, and the retract hooked
                    # the bar and pulled the closed drawer 5 cm open)
                    drawer = self.sub == "close" and not self._revolute
                    T[:3, 3] -= (0.10 if self.sub == "open" else 0.08 if drawer else 0.05) * T[:3, 0]
                    self.lift_T = T
                    self.lift_q = self._ik_pose(env, q, T) if drawer else None
                if self.sub == "place":  # up and off the placed object first: zeta's arm part was planned
                    T = _world(u.agent.tcp.pose)  # with it held, so the way back along it can sweep through it
                    T[:3, 3] += PLACE_LIFT[0] * np.array([0.0, 0.0, 1.0]) - PLACE_LIFT[1] * T[:3, 0]
                    self.lift_T = T
        elif self.phase == "lift":  # back out along the gripper axis before retracting along zeta
            if self.lift_T is not None:
                T_tcp = _world(u.agent.tcp.pose)
                p = T_tcp[:3, 3]
                step_q = self.lift_q if self.lift_q is not None else self._servo(env, q, self.lift_T, T_tcp)
                a = self._joint_action(q, step_q)
                reached = float(np.linalg.norm(self.lift_T[:3, 3] - p)) < 0.01
            else:
                a = self._joint_action(q, self.pre_q)
                reached = self._arm_reached(q, self.pre_q, 0.02)
            self.count += 1
            if reached or self.count > (15 if self.lift_q is not None else 6 if self.sub == "close" else 12):
                self.phase, self.count = "retract", 0
                self.ai = len(self.arm_wp) - 2  # the last entry is the grasp itself
        elif self.phase == "retract" and self.sub in ("open", "close"):  # after a handle: straight to rest
            a = self._joint_action(q, self.rest_arm)
            self.count += 1
            if self._arm_reached(q, self.rest_arm, 0.04) or self.count > 10:
                self.phase = "hold"
        elif self.phase == "retract":  # back along zeta's arm waypoints, pursued as on the way in
            cur = np.r_[q[self.torso_i], q[self.arm_i]]
            while self.ai > 0 and float(np.max(np.abs(self.arm_wp[self.ai - 1] - cur))) <= ARM_LOOKAHEAD:
                self.ai, self.count = self.ai - 1, 0
            tgt = self.arm_wp[max(self.ai, 0)]
            a = self._joint_action(q, tgt)
            self.count += 1
            if self.ai <= 0 and self._arm_reached(q, tgt, 0.04):
                self.phase = "hold"
            elif self.count > 8:  # stalled (contact, limits): go on
                self.ai, self.count = self.ai - 1, 0
                if self.ai < 0:
                    self.phase = "hold"
        if self.phase == "hold":  # full speed back to rest, gently at the end (static needs |qvel| <= 0.2)
            far = not self._arm_reached(q, self.rest_arm, 0.05)
            a = self._joint_action(q, self.rest_arm) * (1.0 if far else 0.5)
        a[g] = self.grip
        return torch.as_tensor(a, dtype=torch.float32)

    def _start_push(self, env, q: np.ndarray, T_grasp: np.ndarray) -> None:
        """Enter the push phase with the TCP pose ``T_grasp`` held fixed on the moving handle link
        (Open: the grasp just made; Close: the open fingers around the bar, which they reach while
        the link moves), and the handle's place from the base kept (see _follow_handle)."""
        u = env.unwrapped
        self.grasp_in_link = np.linalg.inv(_world(u.handle_link.pose)) @ T_grasp
        self.handle_in_base = self._handle_polar(env, q)
        self.orbit = self._revolute and self._orbit_geometry(env, q)
        self.slipped = 0
        self.phase, self.count = "push", 0

    def _handle_polar(self, env, q: np.ndarray) -> np.ndarray:
        """(distance, bearing) from the base, in its heading frame, of the point the base keeps
        in place while the handle moves: for Open, the wrist of the held pose (the wrist flex
        joint, WRIST_TO_TCP behind the TCP along the approach); for Close, the handle.

        Opening, following the wrist keeps the shoulder-to-wrist reach of the grasp while a door
        turns the approach: the handle's place alone lets the turning gripper carry the wrist
        past the handle until the arm is straight (measured: elbow and shoulder lift at 0 after
        ~0.8 rad, then the bar slips out). Closing pushes with open fingers that may lag the
        door; there the wrist point made the base lose the door (measured: fridge 0/10 seeds)."""
        u = env.unwrapped
        if self.sub == "open":
            G = _world(u.handle_link.pose) @ self.grasp_in_link
            d = (G[:3, 3] - WRIST_TO_TCP * G[:3, 0])[:2] - q[:2]
        else:
            d = u.handle_point()[0].cpu().numpy()[:2] - q[:2]
        return np.array([float(np.hypot(*d)), wrap_angle(math.atan2(d[1], d[0]) - q[2])])

    def _follow_handle(self, env, q: np.ndarray) -> np.ndarray:
        """(v, w) keeping the handle (the wrist, when opening: see _handle_polar) where it was
        from the base at the grasp (backing up as a drawer or door comes out, following it in
        when closing, turning with a door's swing), so that the arm works near its grasp
        configuration instead of running out of reach. A base whose lateral axis points at a
        door's hinge (``self.orbit``) turns at the door's rate and drives at the matching orbit
        speed, so that it moves rigidly with the door and the arm stays as it grasped.

        The point at (hx, hy) in the base frame moves as d(hx)/dt = -v + w hy and
        d(hy)/dt = -w hx when the base drives: both coordinates are steerable while hx != 0, so
        (v, w) are solved for a proportional return to the grasp-time (hx0, hy0). Controlling
        the distance alone stalls with the handle beside the base (driving does not change it)."""
        (r0, b0), (r, b) = self.handle_in_base, self._handle_polar(env, q)
        hx0, hy0, hx, hy = r0 * math.cos(b0), r0 * math.sin(b0), r * math.cos(b), r * math.sin(b)
        if self.orbit:  # turn with the door about its hinge (feed-forward), correcting the handle's drift
            axis, hinge, _ = self._joint_frame(env)
            wz = float(axis[2]) * float(env.unwrapped.art.get_qvel()[0, 0])  # the door's world yaw rate
            rel = q[:2] - hinge[:2]
            v_ff = float(np.array([-wz * rel[1], wz * rel[0]]) @ np.array([math.cos(q[2]), math.sin(q[2])]))
            k = 1.0  # 1/s
            w = float(np.clip(wz - k * (hy0 - hy) / math.copysign(max(abs(hx), 0.3), hx), -1.5, 1.5))
            v = float(np.clip(v_ff + (w - wz) * hy - k * (hx0 - hx), -V_MAX, V_MAX))
            return np.array([v / V_MAX, w / W_MAX])
        k = 3.0  # 1/s
        w = float(np.clip(-k * (hy0 - hy) / math.copysign(max(abs(hx), 0.15), hx), -1.5, 1.5))
        v = float(np.clip(w * hy - k * (hx0 - hx), -0.8, 0.8))
        return np.array([v / V_MAX, w / W_MAX])

    def _joint_frame(self, env) -> tuple[np.ndarray, np.ndarray, str]:
        """The fixture joint's world axis, its origin (world) and its type."""
        u = env.unwrapped
        fix = u.ctx.layout.fixture(u.art_name)
        j = fix.links[0].joint
        axis = fix.to_world(np.asarray(j.axis, dtype=np.float64)) - fix.to_world(np.zeros(3))
        return axis, fix.to_world(np.asarray(j.origin, dtype=np.float64)), j.type

    def _joint_motion(self, env, direction: float, lead: float) -> np.ndarray:
        """4x4 world motion of the handle link a little further (``lead`` metres at the handle)
        along its joint's path: a translation along the drawer's axis, or a rotation about the
        door's hinge."""
        axis, hinge, kind = self._joint_frame(env)
        M = np.eye(4)
        if kind == "prismatic":
            M[:3, 3] = direction * lead * axis
            return M
        r = env.unwrapped.handle_point()[0].cpu().numpy() - hinge
        R = _axis_angle(axis, direction * lead / max(float(np.hypot(r[0], r[1])), 0.1))
        M[:3, :3], M[:3, 3] = R, hinge - R @ hinge
        return M

    def _moved_direction(self, env, v) -> np.ndarray:
        """World direction of the fixture-frame direction ``v`` of the handle link, as the
        joint has moved it (a door's turns with it, a drawer's does not)."""
        u = env.unwrapped
        fix = u.ctx.layout.fixture(u.art_name)
        axis, _, kind = self._joint_frame(env)
        d = fix.to_world(np.asarray(v, dtype=np.float64)) - fix.to_world(np.zeros(3))
        return _axis_angle(axis, float(u.art.get_qpos()[0, 0])) @ d if kind == "revolute" else d

    def _bar_axis(self, env) -> np.ndarray:
        """World direction of the handle bar (its longest side), as the joint has moved it."""
        fix = env.unwrapped.ctx.layout.fixture(env.unwrapped.art_name)
        return self._moved_direction(env, np.eye(3)[int(np.argmax(fix.handle.half_size))])

    def _handle_grasp(self, env, back: float) -> np.ndarray:
        """World TCP pose grasping the handle bar ``back`` metres before it: the approach is the
        one chosen for this attempt (see _handle_approach), the fingers close across the bar
        (the roll nearer the current one). Zeta's own final orientation is only as exact as the
        region tolerances, and a few degrees of roll or tilt make the fingers slip off a 2 cm bar."""
        u = env.unwrapped
        if self.grasp_in_link is not None and self._revolute:  # again on a turned door: the first grasp, turned with it
            G = _world(u.handle_link.pose) @ self.grasp_in_link
            G[:3, 3] -= back * G[:3, 0]
            return G
        bar = self._bar_axis(env)
        T = _world(u.agent.tcp.pose)
        R_WB = _world(u.agent.base_link.pose)[:3, :3]
        if self.handle_a_base is None or self.sub != "open":  # an Open attempt keeps the approach it chose
            self.handle_a_base = R_WB.T @ self._handle_approach(env, bar)
        a = R_WB @ self.handle_a_base
        y = np.cross(bar, a)
        y /= np.linalg.norm(y)
        if y @ T[:3, 1] < 0:
            y = -y
        G = np.eye(4)
        G[:3, :3] = np.stack([a, y, np.cross(a, y)], axis=1)
        G[:3, 3] = u.handle_point()[0].cpu().numpy() - back * a
        return G

    def _handle_approach(self, env, bar: np.ndarray) -> np.ndarray:
        """World approach (unit) of a handle grasp attempt, from zeta's final approach.

        Across a horizontal bar (fingers closing vertically) zeta's approach is kept:
        the handle family admits 45 degrees of azimuth, and turning the gripper square to the
        front from there can lie beyond the arm's reach from where the base stands (measured:
        32 cm short, the servo drifting off the bar). A vertical bar is approached horizontally,
        and for an Open as square to the front as the arm reaches from the base (HANDLE_OBLIQUE_MAX, else
        the least oblique of a few steps towards zeta's azimuth that IK reaches): at zeta's 30
        to 45 degrees the open outer finger touches the panel behind the bar before the fingers
        straddle it."""
        u = env.unwrapped
        a = _world(u.agent.base_link.pose)[:3, :3] @ self.approach_R[:, 0]
        if abs(float(bar[2])) <= 0.5:  # a horizontal bar: zeta's approach
            return a / np.linalg.norm(a)
        a[2] = 0.0
        a /= np.linalg.norm(a)
        if self.sub != "open":  # Close pushes with open fingers: any side of the bar will do
            return a
        n = self._moved_direction(env, (-1.0, 0.0, 0.0))  # into the front
        n[2] = 0.0
        n /= np.linalg.norm(n)
        zeta = math.atan2(float(np.cross(n, a) @ bar), float(n @ a))
        if abs(zeta) <= HANDLE_OBLIQUE_MAX:
            return a
        q = u.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        p = u.handle_point()[0].cpu().numpy()
        for ang in np.linspace(math.copysign(HANDLE_OBLIQUE_MAX, zeta), zeta, 5):
            c = _axis_angle(bar, float(ang)) @ n
            y = np.cross(bar, c)
            G = np.eye(4)
            G[:3, :3] = np.stack([c, y / np.linalg.norm(y), bar], axis=1)
            G[:3, 3] = p - self.pre_back * c
            qs = self._ik_pose(env, q, G)
            X = _world(u.agent.base_link.pose)
            pf, _ = self.chain.forward(qs[None])
            if float(np.linalg.norm(X[:3, :3] @ pf[0] + X[:3, 3] - G[:3, 3])) < 0.005:
                return c
        return a

    def _sweep_waypoints(self, env) -> list[np.ndarray]:
        """World TCP poses, at the door's current angle, that take a fist from the handle around
        the door's free edge to its inner face: out from the bar, beyond the edge, behind the
        inner face, then along it. From there the push moves the last pose with the door.

        Pulling a vertical bar grasped from the front turns the gripper with the door, and past
        ~0.4-0.9 rad the arm cannot follow and the bar slips out. Pushing the inner face needs
        no grip: the fist lies along the panel (approach from the edge towards the hinge,
        fingers closing across the panel) and may lag the door's rotation."""
        u = env.unwrapped
        fix = u.ctx.layout.fixture(u.art_name)
        link = fix.links[0]
        panel = next(p for p in link.parts if p.name == "panel")
        (cx, cy, _), (hx, hy, _) = panel.center, panel.half_size
        y_hinge = float(link.joint.origin[1])
        sgn = 1.0 if cy > y_hinge else -1.0  # the free edge's side from the hinge, along local y
        y_edge, x_in, x_out = cy + sgn * hy, cx - hx, cx + hx
        z = float(fix.handle.center[2])
        axis, hinge, _ = self._joint_frame(env)
        R = _axis_angle(axis, float(u.art.get_qpos()[0, 0]))

        def world(x: float, y: float) -> np.ndarray:
            return hinge + R @ (fix.to_world(np.array([x, y, z])) - hinge)

        def along(v) -> np.ndarray:
            return R @ (fix.to_world(np.asarray(v, dtype=np.float64)) - fix.to_world(np.zeros(3)))

        z_g = along((0.0, 0.0, 1.0))
        z_g = z_g if z_g @ _world(u.agent.tcp.pose)[:3, 2] >= 0 else -z_g
        a = along((0.0, -sgn, 0.0))  # from the free edge towards the hinge
        T_sweep = np.eye(4)
        T_sweep[:3, :3] = np.stack([a, np.cross(z_g, a), z_g], axis=1)
        T_out = _world(u.agent.tcp.pose)
        T_out[:3, 3] = world(x_out + 0.14, float(fix.handle.center[1]))
        poses = [T_out]
        for x, y in (
            (x_out + 0.14, y_edge + sgn * 0.10),
            (x_in - 0.04, y_edge + sgn * 0.10),
            (x_in - 0.03, y_edge - sgn * 0.06),
        ):
            T = T_sweep.copy()
            T[:3, 3] = world(x, y)
            poses.append(T)
        return poses

    def _orbit_geometry(self, env, q: np.ndarray) -> bool:
        """Whether the base's lateral axis points at the door's hinge (within ORBIT_TOL): then
        driving while turning at the door's rate carries the base rigidly with the door, and the
        arm can keep its grasp configuration (see sims.scenes.door_orbit, which picks such goals
        for Close of a door)."""
        from sims.scenes.door_orbit import off_perpendicular

        _, hinge, _ = self._joint_frame(env)
        return float(off_perpendicular(hinge[:2], q[None, :3])[0]) < ORBIT_TOL

    @property
    def _revolute(self) -> bool:
        return self._joint_type == "revolute"

    def _ik_pose(
        self,
        env,
        q: np.ndarray,
        T_goal: np.ndarray,
        soft_axis: np.ndarray | None = None,
        orientation_weight: float = 0.3,
        q_ref: np.ndarray | None = None,
    ) -> np.ndarray:
        """Torso + arm putting the TCP at world pose ``T_goal`` from the current base (damped least
        squares from the current configuration; orientation weighted ``orientation_weight`` m/rad,
        0 for position only; rotation about the world ``soft_axis``, e.g. a handle bar's, only
        0.05 m/rad: it is followed where the arm can, and given up first where it cannot).
        ``q_ref`` (torso + arm): the redundant joints are drawn towards it in the task's null
        space (zeta's end: the arm stays in the collision-free shape the planner found, where
        plain DLS lets the elbow wander into a fridge's wall)."""
        X = _world(env.unwrapped.agent.base_link.pose)
        p_b = X[:3, :3].T @ (T_goal[:3, 3] - X[:3, 3])
        R_b = X[:3, :3].T @ T_goal[:3, :3]
        qa = np.r_[q[self.torso_i], q[self.arm_i]][None].astype(np.float64)
        W = np.diag(np.r_[np.ones(3), np.full(3, orientation_weight)])  # task weights (rows mix the rotation axes)
        if soft_axis is not None:
            b = X[:3, :3].T @ soft_axis
            W[3:, 3:] = orientation_weight * (np.eye(3) - np.outer(b, b)) + 0.05 * np.outer(b, b)
        for _ in range(30):
            p, R, J = self.chain.forward(qa, with_jacobian=True)
            e = W @ np.r_[p_b - p[0], _rotvec(R_b @ R[0].T)]
            if np.linalg.norm(e) < 1e-3:
                break
            Jw = W @ J[0]
            A = Jw @ Jw.T + 0.05**2 * np.eye(6)
            dq = Jw.T @ np.linalg.solve(A, e)
            if q_ref is not None:
                null = np.eye(len(dq)) - Jw.T @ np.linalg.solve(A, Jw)
                dq += null @ (NULL_GAIN * (q_ref - qa[0]))
            qa = np.clip(qa + dq[None], self._lo, self._hi)
        return qa[0]

    def _grasp_target(self, env, back: float = 0.0) -> np.ndarray:
        """World TCP pose on the target from where the base actually is, ``back`` metres before it
        along the approach, orientation included: zeta's final gripper orientation in the base
        frame, or for a handle the grasp across the bar (see _handle_grasp)."""
        u = env.unwrapped
        if u.sub.type in ("open", "close"):
            return self._handle_grasp(env, back)
        if u.sub.type == "place":
            goal = u.goal_position()[0].cpu().numpy() + (u.agent.tcp.pose.p[0] - u.obj.pose.p[0]).cpu().numpy()
        else:  # the grasp point of the object where it is now (its centre, or a bowl's rim point)
            from sims.scenes.grasp_points import grasp_point

            goal = grasp_point(self.grasp_obj, u.obj.pose.p[0].cpu().numpy(), u.sub.target.target.families[0])
        R_WB = _world(u.agent.base_link.pose)[:3, :3]
        G = np.eye(4)
        G[:3, :3] = R_WB @ self.approach_R
        if u.sub.type == "pick":  # the palm outside the object, with a margin for the servo's error
            back = max(back, u.sub.target.target.standoff_at(G[:3, :3]) + PALM_MARGIN)
        G[:3, 3] = goal - back * G[:3, 0]
        return G

    def _servo(self, env, q: np.ndarray, G: np.ndarray, T_tcp: np.ndarray) -> np.ndarray:
        """Torso + arm for a TCP pose at most ``SERVO_STEP`` from the current TCP (world ``T_tcp``) on
        the straight line to ``G``, turned at most ``SERVO_ROT_STEP`` towards G's orientation. A
        joint-space move to the final pose would bend the TCP path and let the fingers sweep into
        a round object and roll it away; the whole turn at once (zeta's end can be ~1 rad of roll
        off a handle grasp) leaves the 30-step IK centimetres off and jumping between branches."""
        p, R = T_tcp[:3, 3], T_tcp[:3, :3]
        d = G[:3, 3] - p
        n = float(np.linalg.norm(d))
        T = G.copy()
        if n > SERVO_STEP:
            T[:3, 3] = p + d * (SERVO_STEP / n)
        w = _rotvec(G[:3, :3] @ R.T)  # world rotation from the current TCP orientation to G's
        th = float(np.linalg.norm(w))
        if th > SERVO_ROT_STEP:
            T[:3, :3] = _axis_angle(w / th, SERVO_ROT_STEP) @ R
        return self._ik_pose(env, q, T, q_ref=self.zeta_end)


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
        "phase": ex.phase,
        "fail": r.fail,
        "grasped": bool(r.info["grasped"][0]),
        "return": r.ret,
    }
