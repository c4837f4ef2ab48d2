"""Damped-least-squares inverse kinematics of the Franka arm on MuJoCo's site Jacobians."""

import mujoco
import numpy as np

from xskill.sim.kitchen import END_EFFECTOR_SITE

N_ARM_JOINTS = 7
LIMIT_MARGIN = 0.03  # rad kept clear of each joint limit: ctrlrange clips a target silently


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame) that turns `current` into `target` (both 3x3)."""
    quat_target, quat_current, quat_error = np.empty(4), np.empty(4), np.empty(4)
    mujoco.mju_mat2Quat(quat_target, target.ravel())
    mujoco.mju_mat2Quat(quat_current, current.ravel())
    mujoco.mju_negQuat(quat_current, quat_current)
    mujoco.mju_mulQuat(quat_error, quat_target, quat_current)
    velocity = np.empty(3)
    mujoco.mju_quat2Vel(velocity, quat_error, 1.0)
    return velocity


class ArmIK:
    """Joint targets for an end-effector pose, solved on a private MjData.

    The redundant seventh degree of freedom is spent in the Jacobian's null space pulling the
    arm towards `rest_posture` (by `rest_gain` of the way per solve, at most `max_drift` rad per
    joint, so the elbow drifts slowly instead of whipping), which keeps the arm in one shape.
    """

    def __init__(self, model: mujoco.MjModel, rest_posture: np.ndarray, damping: float = 0.05,
                 rotation_weight: float = 0.5, rest_gain: float = 0.05, max_drift: float = 0.01):
        self.model = model
        self.data = mujoco.MjData(model)
        self.site = model.site(END_EFFECTOR_SITE).id
        self.lower = model.jnt_range[:N_ARM_JOINTS, 0] + LIMIT_MARGIN
        self.upper = model.jnt_range[:N_ARM_JOINTS, 1] - LIMIT_MARGIN
        self.rest_posture = np.asarray(rest_posture, dtype=np.float64)
        self.damping = damping
        self.rotation_weight = rotation_weight
        self.rest_gain = rest_gain
        self.max_drift = max_drift
        self._jac_pos = np.zeros((3, model.nv))
        self._jac_rot = np.zeros((3, model.nv))

    def forward(self, arm_qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position and rotation matrix for these arm joint angles."""
        self.data.qpos[:N_ARM_JOINTS] = arm_qpos
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site].copy(), self.data.site_xmat[self.site].reshape(3, 3).copy()

    def solve(self, arm_qpos: np.ndarray, position: np.ndarray, rotation: np.ndarray,
              iterations: int = 8, max_joint_step: float = 0.2) -> np.ndarray:
        """Arm joint angles near `arm_qpos` placing the end effector at (position, rotation)."""
        q = np.clip(np.asarray(arm_qpos, dtype=np.float64), self.lower, self.upper)
        for _ in range(iterations):
            current_position, current_rotation = self.forward(q)
            mujoco.mj_comPos(self.model, self.data)
            mujoco.mj_jacSite(self.model, self.data, self._jac_pos, self._jac_rot, self.site)
            jacobian = np.vstack([
                self._jac_pos[:, :N_ARM_JOINTS],
                self.rotation_weight * self._jac_rot[:, :N_ARM_JOINTS],
            ])
            error = np.concatenate([
                position - current_position,
                self.rotation_weight * rotation_error(rotation, current_rotation),
            ])
            drift = np.clip(self.rest_gain * (self.rest_posture - q), -self.max_drift, self.max_drift)
            step = self._limited_step(q, jacobian, error, drift / iterations)
            step *= min(1.0, max_joint_step / max(np.abs(step).max(), 1e-12))
            q = np.clip(q + step, self.lower, self.upper)
            if np.linalg.norm(error) < 1e-4:
                break
        return q

    def _limited_step(self, q: np.ndarray, jacobian: np.ndarray, error: np.ndarray,
                      drift: np.ndarray) -> np.ndarray:
        """DLS step in which joints pressed against a limit are frozen, so the task is solved
        with the joints that can still move (clipping alone would leave the error unsolved)."""
        free = np.ones(N_ARM_JOINTS, dtype=bool)
        for _ in range(N_ARM_JOINTS):
            active = jacobian * free
            gram = active @ active.T + self.damping**2 * np.eye(len(error))
            step = active.T @ np.linalg.solve(gram, error)
            null_projector = np.diag(free.astype(float)) - active.T @ np.linalg.solve(gram, active)
            step += null_projector @ drift
            blocked = free & (((q <= self.lower + 1e-6) & (step < 0)) | ((q >= self.upper - 1e-6) & (step > 0)))
            if not blocked.any():
                return step
            free &= ~blocked
        return step
