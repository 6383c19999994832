"""Scripted experts: a palm-pose servo that moves like a careful teleoperator (speed-limited, smooth, with a
little low-pass noise) toward a target pose that the task's expert recomputes every step from privileged
state, so it corrects its own errors. Each task's expert subclasses ``PoseServoExpert`` and provides
``target_palm()`` (and, optionally, ``hand_target()``).

The blind expert of each task is the same controller with one belief replaced by its nominal value (the
in-hand pose of a grasp with no offset, or the nominal surface pose): the gap between the two success rates is
what touch can close.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from sata.robot import ARM_JOINTS, ROBOT_JOINTS


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation rad) between two (4, 4) poses."""
    dR = Rotation.from_matrix(T_a[:3, :3].T @ T_b[:3, :3])
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), float(dR.magnitude())


class PoseServoExpert:
    """Moves a tool frame (the held object, or the thumb pad) toward ``target_tool()`` at bounded speed; the
    palm follows through ``tool_in_palm()`` (the expert's belief of where the tool sits in the hand), and the
    hand holds ``hand_target()``. Interpolating the tool, not the palm, keeps the object's path straight."""

    speed_m_s = 0.08  # free-space palm speed
    insert_speed_m_s = 0.02  # speed of contact phases (tasks use it)
    turn_rad_s = 1.0
    noise_m = 0.0002  # std of the low-pass position noise
    noise_rad = 0.002
    noise_tau_s = 0.3

    # The arm this servo drives: None on a one-armed robot; "left_" / "right_" on two (its joints are the 28
    # from "<side>arm_x" on; its noise is drawn from its own stream).
    side: str | None = None

    def __init__(self, env, blind: bool = False, seed: int | None = None):
        self.env = env.unwrapped if hasattr(env, "unwrapped") else env
        self.blind = blind
        self.seed = seed
        self._q0 = self.env.joint_names.index(f"{self.side or ''}arm_x")  # this arm's first joint

    def reset(self) -> None:
        env = self.env
        seed = env.episode_seed if self.seed is None else self.seed
        salt = [] if self.side is None else [env.sides.index(self.side)]
        self.rng = np.random.default_rng([0 if seed is None else seed, int(self.blind), 7, *salt])
        self.T_cmd = env.palm_pose(self.side) @ self.tool_in_palm()
        self.q_arm = env.robot.q[self._q0 : self._q0 + len(ARM_JOINTS)]
        self._noise = np.zeros(6)

    def resync(self, action: np.ndarray) -> None:
        """Makes ``action`` (the whole robot's joint targets, in ``env.joint_names`` order) this servo's last
        command, as if it had issued it: its arm's targets become the IK seed, and the command pose the tool's
        pose at the palm they put it at. A learner drove the last step (DAgger labelling, ``sata.data.dagger``):
        the next ``act`` moves on from where the learner's command is, at the servo's own bounded speed."""
        q_arm = np.asarray(action, dtype=np.float64)[self._q0 : self._q0 + len(ARM_JOINTS)]
        self.q_arm = q_arm.copy()
        self.T_cmd = self.env.palm_for_arm_q(q_arm, side=self.side) @ self.tool_in_palm()

    # ---- what a task's expert provides -------------------------------------------------------------
    def target_tool(self) -> np.ndarray:
        """(4, 4) world pose the tool should move to now."""
        raise NotImplementedError

    def tool_in_palm(self) -> np.ndarray:
        """(4, 4) pose of the tool in the palm frame, as the expert believes it."""
        raise NotImplementedError

    def hand_target(self) -> np.ndarray:
        return self.env.q_hand_closed[self._q0 + len(ARM_JOINTS) : self._q0 + len(ROBOT_JOINTS)]

    # ---- the servo ---------------------------------------------------------------------------------
    def reached(self, T_target: np.ndarray, tol_m: float, tol_rad: float) -> bool:
        """The command has arrived at ``T_target``, and the believed tool is at the command."""
        dp, dr = pose_error(self.T_cmd, T_target)
        ap, ar = pose_error(self.env.palm_pose(self.side) @ self.tool_in_palm(), self.T_cmd)
        return dp < 1e-5 and dr < 1e-4 and ap < tol_m and ar < tol_rad

    def act(self, obs=None) -> np.ndarray:
        env = self.env
        T_target = self.target_tool()
        dt = env.dt_s
        # Step the command toward the target at bounded linear and angular speed.
        dp = T_target[:3, 3] - self.T_cmd[:3, 3]
        dist = np.linalg.norm(dp)
        v = self.speed_m_s if dist > 0.005 else max(self.insert_speed_m_s, self.speed_m_s * dist / 0.005)
        frac_p = min(1.0, v * dt / dist) if dist > 0 else 1.0
        R0, R1 = Rotation.from_matrix(self.T_cmd[:3, :3]), Rotation.from_matrix(T_target[:3, :3])
        ang = (R0.inv() * R1).magnitude()
        frac_r = min(1.0, self.turn_rad_s * dt / ang) if ang > 0 else 1.0
        T = np.eye(4)
        T[:3, 3] = self.T_cmd[:3, 3] + frac_p * dp
        T[:3, :3] = Slerp([0, 1], Rotation.concatenate([R0, R1]))(frac_r).as_matrix()
        self.T_cmd = T
        # Low-pass noise on top of the command (an Ornstein-Uhlenbeck process).
        a = dt / self.noise_tau_s
        scale = np.r_[np.full(3, self.noise_m), np.full(3, self.noise_rad)]
        self._noise += -a * self._noise + np.sqrt(2 * a) * scale * self.rng.standard_normal(6)
        Tn = T.copy()
        Tn[:3, 3] += self._noise[:3]
        Tn[:3, :3] = Rotation.from_rotvec(self._noise[3:]).as_matrix() @ T[:3, :3]
        self.q_arm = env.arm_q_for_palm(Tn @ np.linalg.inv(self.tool_in_palm()), q_near=self.q_arm, side=self.side)
        return np.concatenate([self.q_arm, self.hand_target()]).astype(np.float32)
