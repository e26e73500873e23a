"""Handles of drawers and doors (Open, Close): the grasp across the bar, the handle moved along
its joint's path with the base following, and, for a door ajar whose bar slipped out, a fist
pushing its inner face."""

from __future__ import annotations

import math

import numpy as np

from mpahrl.geometry import axis_angle_matrix, rotation_vector, wrap_angle
from mpahrl.ik.pose_ik import PoseIK
from sims.envs.subtask_view import SubtaskView
from sims.policies.expert.phases import ExpertPlan, ExpertState, Phase
from sims.policies.expert.tracking import V_MAX, W_MAX

ORBIT_TOL = math.radians(15.0)
"""Largest deviation of the base heading from perpendicular to the hinge direction for which
the base follows a door by orbiting its hinge."""
WRIST_TO_TCP = 0.305
"""m from the wrist flex joint to the TCP (gripper_link) with the wrist straight (Fetch URDF)."""
SWEEP_MIN_OPEN = 0.3
"""rad: a door open this far whose handle slips out of the fingers is pushed open from its inner
face instead of grasped again."""
HANDLE_OBLIQUE_MAX = math.radians(10.0)
"""rad: the azimuth off the handle front's inward normal up to which a vertical bar is approached
where the arm reaches (see HandleScript.approach)."""
PRE_STEPS = 30
"""Most control steps of an Open's pre-grasp servo; it ends earlier once the TCP is on its pose
(position and PRE_ROT_TOL): a handle grasp may turn the gripper ~1.5 rad from zeta's end."""
OPEN_LEAD = 0.05
"""m along the joint's path that an Open's grasp target leads the handle each step: shorter opens
a fridge too slowly to leave time for the way back to rest, longer pulls the bar out of the
fingers."""
SHUT_STEPS = 4
"""Control steps a Close holds the articulation shut and still before releasing it."""
FOLLOW_SPEED = 0.6 * V_MAX
"""m/s: the base speed up to which a door is pushed shut (its rate times the base's distance from
the hinge); faster, a base orbiting at V_MAX falls behind and the open fingers lose the bar."""
PRE_ROT_TOL = 0.1
"""rad: the pre-grasp orientation error below which the approach along the gripper axis starts."""


class HandleScript:
    """The handle geometry and motions of one Open or Close episode."""

    def __init__(self, view: SubtaskView, plan: ExpertPlan, ik: PoseIK, cols: np.ndarray) -> None:
        """``cols``: the torso + arm qpos indices (the IK's order)."""
        self.view, self.plan, self.ik, self.cols = view, plan, ik, cols
        fix = view.fixture
        self.joint_type = fix.links[0].joint.type
        self.revolute = self.joint_type == "revolute"

    # --- geometry ------------------------------------------------------------------------------
    def joint_frame(self) -> tuple[np.ndarray, np.ndarray, str]:
        """The fixture joint's world axis, its origin (world) and its type."""
        fix = self.view.fixture
        j = fix.links[0].joint
        axis = fix.to_world(np.asarray(j.axis, dtype=np.float64)) - fix.to_world(np.zeros(3))
        return axis, fix.to_world(np.asarray(j.origin, dtype=np.float64)), j.type

    def joint_motion(self, direction: float, lead: float) -> np.ndarray:
        """4x4 world motion of the handle link ``lead`` metres (at the handle) further along its
        joint's path: a translation along a drawer's axis, a rotation about a door's hinge."""
        axis, hinge, kind = self.joint_frame()
        M = np.eye(4)
        if kind == "prismatic":
            M[:3, 3] = direction * lead * axis
            return M
        r = self.view.handle_point() - hinge
        R = axis_angle_matrix(axis, direction * lead / max(float(np.hypot(r[0], r[1])), 0.1))
        M[:3, :3], M[:3, 3] = R, hinge - R @ hinge
        return M

    def moved_direction(self, v) -> np.ndarray:
        """World direction of the fixture-frame direction ``v`` of the handle link, as the joint
        has moved it (a door's turns with it, a drawer's does not)."""
        fix = self.view.fixture
        axis, _, kind = self.joint_frame()
        d = fix.to_world(np.asarray(v, dtype=np.float64)) - fix.to_world(np.zeros(3))
        return axis_angle_matrix(axis, self.view.joint_position()) @ d if kind == "revolute" else d

    def bar_axis(self) -> np.ndarray:
        """World direction of the handle bar (its longest side), as the joint has moved it."""
        return self.moved_direction(np.eye(3)[int(np.argmax(self.view.fixture.handle.half_size))])

    def orbit_geometry(self, q: np.ndarray) -> bool:
        """Whether the base's lateral axis points at the door's hinge (within ORBIT_TOL): then
        driving while turning at the door's rate carries the base rigidly with the door (see
        sims.scenes.door_orbit, which picks such goals for Close of a door)."""
        from sims.scenes.door_orbit import off_perpendicular

        _, hinge, _ = self.joint_frame()
        return float(off_perpendicular(hinge[:2], q[None, :3])[0]) < ORBIT_TOL

    # --- the grasp -----------------------------------------------------------------------------
    def grasp_pose(self, st: ExpertState, back: float) -> np.ndarray:
        """World TCP pose grasping the bar ``back`` metres before it: the approach chosen for this
        attempt (see ``approach``), the fingers closing across the bar (the roll nearer the
        current one). Zeta's own final orientation is only as exact as the region tolerances,
        and a few degrees of roll or tilt make the fingers slip off a 2 cm bar."""
        v = self.view
        if st.grasp_in_link is not None and self.revolute:  # again on a turned door: the first grasp, turned with it
            G = v.handle_link_pose() @ st.grasp_in_link
            G[:3, 3] -= back * G[:3, 0]
            return G
        bar = self.bar_axis()
        T = v.tcp_pose()
        R_WB = v.base_pose()[:3, :3]
        if st.handle_a_base is None or v.kind != "open":  # an Open attempt keeps the approach it chose
            st.handle_a_base = R_WB.T @ self.approach(bar)
        a = R_WB @ st.handle_a_base
        y = np.cross(bar, a)
        y /= np.linalg.norm(y)
        if y @ T[:3, 1] < 0:
            y = -y
        G = np.eye(4)
        G[:3, :3] = np.stack([a, y, np.cross(a, y)], axis=1)
        G[:3, 3] = v.handle_point() - back * a
        return G

    def approach(self, bar: np.ndarray) -> np.ndarray:
        """World approach (unit) of a grasp attempt, from zeta's final approach.

        Across a horizontal bar zeta's approach is kept (the handle family admits 45 degrees of
        azimuth, and squaring up from there can lie beyond reach from where the base stands). A
        vertical bar is approached horizontally, and for an Open as square to the front as the
        arm reaches (HANDLE_OBLIQUE_MAX, else the least oblique of a few steps towards zeta's
        azimuth that IK reaches): at zeta's 30 to 45 degrees the open outer finger touches the
        panel behind the bar before the fingers straddle it."""
        v = self.view
        X_WB = v.base_pose()
        a = X_WB[:3, :3] @ self.plan.approach_R[:, 0]
        if abs(float(bar[2])) <= 0.5:  # a horizontal bar: zeta's approach
            return a / np.linalg.norm(a)
        a[2] = 0.0
        a /= np.linalg.norm(a)
        if v.kind != "open":  # Close pushes with open fingers: any side of the bar will do
            return a
        n = self.moved_direction((-1.0, 0.0, 0.0))  # into the front
        n[2] = 0.0
        n /= np.linalg.norm(n)
        zeta = math.atan2(float(np.cross(n, a) @ bar), float(n @ a))
        if abs(zeta) <= HANDLE_OBLIQUE_MAX:
            return a
        qa = v.qpos()[self.cols]
        p = v.handle_point()
        for ang in np.linspace(math.copysign(HANDLE_OBLIQUE_MAX, zeta), zeta, 5):
            c = axis_angle_matrix(bar, float(ang)) @ n
            y = np.cross(bar, c)
            G = np.eye(4)
            G[:3, :3] = np.stack([c, y / np.linalg.norm(y), bar], axis=1)
            G[:3, 3] = p - self.plan.pre_back * c
            qs = self.ik.solve(X_WB, qa, G)
            pf, _ = self.ik.chain.forward(qs[None])
            if float(np.linalg.norm(X_WB[:3, :3] @ pf[0] + X_WB[:3, 3] - G[:3, 3])) < 0.005:
                return c
        return a

    def turned_onto(self, G: np.ndarray, T_tcp: np.ndarray) -> bool:
        """The TCP's orientation is within PRE_ROT_TOL of the grasp's."""
        return float(np.linalg.norm(rotation_vector(G[:3, :3] @ T_tcp[:3, :3].T))) < PRE_ROT_TOL

    # --- moving the handle ---------------------------------------------------------------------
    def start_push(self, st: ExpertState, q: np.ndarray, T_grasp: np.ndarray) -> None:
        """Enter the push with the TCP pose ``T_grasp`` held fixed on the moving handle link (Open:
        the grasp just made; Close: the open fingers around the bar) and the handle's place from
        the base kept (see ``follow``)."""
        st.grasp_in_link = np.linalg.inv(self.view.handle_link_pose()) @ T_grasp
        st.handle_in_base = self.kept_point(st, q)
        st.orbit = self.revolute and self.orbit_geometry(q)
        st.slipped = st.shut = 0
        st.phase, st.count = Phase.PUSH, 0

    def kept_point(self, st: ExpertState, q: np.ndarray) -> np.ndarray:
        """(distance, bearing) from the base, in its heading frame, of the point the base keeps in
        place while the handle moves: Open, the wrist of the held pose (WRIST_TO_TCP behind the
        TCP), which keeps the shoulder-to-wrist reach while a door turns the approach (the
        handle's place alone lets the wrist run past it until the arm is straight and the bar
        slips out); Close, the handle (open fingers may lag the door, and following the wrist
        lost it)."""
        if self.view.kind == "open":
            G = self.view.handle_link_pose() @ st.grasp_in_link
            d = (G[:3, 3] - WRIST_TO_TCP * G[:3, 0])[:2] - q[:2]
        else:
            d = self.view.handle_point()[:2] - q[:2]
        return np.array([float(np.hypot(*d)), wrap_angle(math.atan2(d[1], d[0]) - q[2])])

    def follow(self, st: ExpertState, q: np.ndarray) -> np.ndarray:
        """(v, w) keeping the handle (Open: the wrist) where it was from the base at the grasp
        (backing up as a drawer or door comes out, following it in when closing, turning with a
        door's swing), so that the arm works near its grasp configuration. An orbiting base
        (``st.orbit``) turns at the door's rate and drives at the matching orbit speed.

        The point at (hx, hy) in the base frame moves as d(hx)/dt = -v + w hy and
        d(hy)/dt = -w hx: both coordinates are steerable while hx != 0, so (v, w) are solved for
        a proportional return to the grasp-time (hx0, hy0) (the distance alone stalls with the
        handle beside the base)."""
        (r0, b0), (r, b) = st.handle_in_base, self.kept_point(st, q)
        hx0, hy0, hx, hy = r0 * math.cos(b0), r0 * math.sin(b0), r * math.cos(b), r * math.sin(b)
        if st.orbit:  # turn with the door about its hinge (feed-forward), correcting the handle's drift
            axis, hinge, _ = self.joint_frame()
            wz = float(axis[2]) * self.view.joint_velocity()  # the door's world yaw rate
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

    def followable_share(self, q: np.ndarray) -> float:
        """Share (0, 1] of the push lead to keep: a door swinging faster than the base can follow
        (FOLLOW_SPEED at the base's distance from the hinge) gets a proportionally shorter lead;
        a drawer, or a slow door, the whole."""
        if not self.revolute:
            return 1.0
        _, hinge, _ = self.joint_frame()
        need = abs(self.view.joint_velocity()) * float(np.hypot(*(q[:2] - hinge[:2])))
        return min(1.0, FOLLOW_SPEED / max(need, 1e-6))

    def sweep_waypoints(self) -> list[np.ndarray]:
        """World TCP poses, at the door's current angle, that take a fist from the handle around
        the door's free edge to its inner face: out from the bar, beyond the edge, behind the
        inner face, then along it. From there the push moves the last pose with the door.

        Pulling a vertical bar grasped from the front turns the gripper with the door, and past
        ~0.4-0.9 rad the arm cannot follow and the bar slips out. Pushing the inner face needs
        no grip: the fist lies along the panel and may lag the door's rotation."""
        v = self.view
        fix = v.fixture
        link = fix.links[0]
        panel = next(p for p in link.parts if p.name == "panel")
        (cx, cy, _), (hx, hy, _) = panel.center, panel.half_size
        y_hinge = float(link.joint.origin[1])
        sgn = 1.0 if cy > y_hinge else -1.0  # the free edge's side from the hinge, along local y
        y_edge, x_in, x_out = cy + sgn * hy, cx - hx, cx + hx
        z = float(fix.handle.center[2])
        axis, hinge, _ = self.joint_frame()
        R = axis_angle_matrix(axis, v.joint_position())

        def world(x: float, y: float) -> np.ndarray:
            return hinge + R @ (fix.to_world(np.array([x, y, z])) - hinge)

        def along(d) -> np.ndarray:
            return R @ (fix.to_world(np.asarray(d, dtype=np.float64)) - fix.to_world(np.zeros(3)))

        z_g = along((0.0, 0.0, 1.0))
        z_g = z_g if z_g @ v.tcp_pose()[:3, 2] >= 0 else -z_g
        a = along((0.0, -sgn, 0.0))  # from the free edge towards the hinge
        T_sweep = np.eye(4)
        T_sweep[:3, :3] = np.stack([a, np.cross(z_g, a), z_g], axis=1)
        T_out = v.tcp_pose()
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
