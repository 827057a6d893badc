"""Arm IK: the arm's chain from its URDF in Pinocchio through placo, body fixed, tool frame task.

Why placo: a weighted QP over tasks with joint and velocity limits as constraints, so
the limits hold by construction. Near singular poses (stretched arm, aligned wrist) the
regularisation grows as manipulability falls, so the arm slows and settles instead of
shaking.
"""

from __future__ import annotations

import numpy as np
import placo

from ik.config import ArmConfig, load


def pose_matrix(position, rotation) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = position
    return t


def rotation_error(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle (rad) between two rotations."""
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


class ArmIK:
    """Joint angles for a tool pose in the body frame."""

    def __init__(self, config: ArmConfig | None = None):
        self.config = config or load()
        cfg = self.config.ik
        arm = self.arm = self.config.arm
        self.joint_names = arm.joints
        # The chain alone (body to tool): the rest of the robot does not move the tool.
        self.robot = placo.RobotWrapper("", placo.Flags.ignore_collisions, arm.chain_urdf)
        m = self.config.limit_margin
        self.lower_limits = arm.lower() + m
        self.upper_limits = arm.upper() - m
        self._found_lower = self._found_upper = None
        self._apply_limits(self.lower_limits, self.upper_limits)
        for name, v in zip(arm.joints, self.config.max_velocity):
            self.robot.set_velocity_limit(name, float(v))
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.mask_fbase(True)
        self.solver.enable_joint_limits(True)
        self.solver.dt = self.config.dt
        self.robot.update_kinematics()
        self.frame_task = self.solver.add_frame_task(arm.tool_frame, self.robot.get_T_world_frame(arm.tool_frame))
        self.frame_task.configure("tool", "soft", float(cfg["position_weight"]), float(cfg["orientation_weight"]))
        self.posture = self.solver.add_joints_task()
        self.posture.set_joints({n: float(v) for n, v in zip(arm.joints, arm.ready)})
        self.posture.configure("posture", "soft", float(cfg["posture_weight"]))
        self.regularization = self.solver.add_regularization_task(float(cfg["regularization"]))
        self._v_offsets = [self.robot.get_joint_v_offset(n) for n in arm.joints]
        self.manipulability = 1.0
        self.set_q(arm.stow)

    # -- state -----------------------------------------------------------------------
    def set_q(self, q) -> None:
        for name, v in zip(self.joint_names, q):
            self.robot.set_joint(name, float(v))
        self.robot.update_kinematics()
        self._limits_around(self.q())

    def q(self) -> np.ndarray:
        return np.array([self.robot.get_joint(n) for n in self.joint_names])

    def tool_pose(self, q=None) -> np.ndarray:
        """4x4 tool pose in the body frame, at q (or the current state)."""
        if q is not None:
            self.set_q(q)
        return np.array(self.robot.get_T_world_frame(self.arm.tool_frame))

    def arm_jacobian(self) -> np.ndarray:
        j = self.robot.frame_jacobian(self.arm.tool_frame, "local_world_aligned")
        return j[:, self._v_offsets]

    # -- solving ---------------------------------------------------------------------
    def _limits_around(self, q) -> None:
        """A joint found past its margin (the stowed arm rests on a hard limit, a robot
        left it there) would make the QP infeasible with velocity limits on: it cannot
        reach the margin in one step. Its limit is where it was found until it comes back
        inside: the arm never goes further out, and is not pulled in without a command."""
        self._apply_limits(np.minimum(self.lower_limits, q), np.maximum(self.upper_limits, q))

    def _tighten_limits(self) -> None:
        """Back to the margin for each joint that has come inside it."""
        q = self.q()
        lower = np.where(q >= self.lower_limits, self.lower_limits, self._found_lower)
        upper = np.where(q <= self.upper_limits, self.upper_limits, self._found_upper)
        self._apply_limits(lower, upper)

    def _apply_limits(self, lower, upper) -> None:
        if np.array_equal(lower, self._found_lower) and np.array_equal(upper, self._found_upper):
            return
        self._found_lower, self._found_upper = lower, upper
        for name, lo, hi in zip(self.joint_names, lower, upper):
            self.robot.set_joint_limits(name, float(lo), float(hi))

    def _update_damping(self) -> None:
        """More regularisation as the arm nears a singular pose."""
        cfg = self.config.ik
        jac = self.arm_jacobian()
        self.manipulability = float(np.sqrt(max(np.linalg.det(jac @ jac.T), 0.0)))
        w0 = float(cfg["manipulability_threshold"])
        extra = float(cfg["singular_damping"]) * max(0.0, 1.0 - self.manipulability / w0) ** 2
        self.regularization.configure("regularization", "soft", float(cfg["regularization"]) + extra)

    def step(self, target: np.ndarray, iterations: int | None = None, velocity_limits: bool = True) -> np.ndarray:
        """A few QP iterations toward `target` (4x4, body frame) from the current state."""
        self.frame_task.T_world_frame = target
        self.solver.enable_velocity_limits(velocity_limits)
        for _ in range(iterations or int(self.config.ik["iterations_per_tick"])):
            self._tighten_limits()
            self._update_damping()
            self.solver.solve(True)
            self.robot.update_kinematics()
        return self.q()

    def _converge(self, target, tol_pos, tol_rot, max_iterations):
        for _ in range(max_iterations):
            q_prev = self.q()
            self.step(target, iterations=1, velocity_limits=False)
            pos_err, rot_err = self.errors(target)
            if (pos_err < tol_pos and rot_err < tol_rot) or np.max(np.abs(self.q() - q_prev)) < 1e-9:
                break
        return self.q(), *self.errors(target)

    def seeds(self, target: np.ndarray) -> list[np.ndarray]:
        """Starting poses for a global solve: the arm's seeds with the first joint (a
        shoulder's yaw) turned toward the target, then turned away from it (the arm
        leaning back over itself). A local solver from one far seed can stall on a joint
        limit."""
        x, y = target[0, 3] - self.arm.shoulder[0], target[1, 3] - self.arm.shoulder[1]
        yaw = float(np.arctan2(y, x)) if np.hypot(x, y) > 0.05 else 0.0
        back = yaw - np.pi if yaw > 0 else yaw + np.pi
        out = []
        for first in (yaw, back):
            for seed in self.arm.seeds:
                q = np.array(seed, float)
                q[0] = np.clip(first, self.lower_limits[0], self.upper_limits[0])
                out.append(q)
        return out

    def solve(self, target: np.ndarray, q0=None, tol_pos=1e-5, tol_rot=1e-4, max_iterations=300):
        """Run to convergence from q0 (or the current state), restarting from `seeds()`
        if that stalls; returns (q, position error m, rotation error rad) of the best."""
        start = self.q() if q0 is None else np.asarray(q0, float)
        best = None
        for seed in [start, *self.seeds(target)]:
            self.set_q(seed)
            q, pe, re = self._converge(target, tol_pos, tol_rot, max_iterations)
            if best is None or pe + 0.1 * re < best[1] + 0.1 * best[2]:
                best = (q, pe, re)
            if pe < tol_pos and re < tol_rot:
                break
        self.set_q(best[0])
        return best

    def errors(self, target: np.ndarray) -> tuple[float, float]:
        t = self.tool_pose()
        return float(np.linalg.norm(t[:3, 3] - target[:3, 3])), rotation_error(t[:3, :3], target[:3, :3])
