"""Arm IK: the project's URDF in Pinocchio through placo, base fixed, tool frame task.

Why placo: a weighted QP over tasks with joint and velocity limits as constraints, so
the limits hold by construction. Near singular poses (stretched arm, aligned wrist) the
regularisation grows as manipulability falls, so the arm slows and settles instead of
shaking.
"""

from __future__ import annotations

import numpy as np
import placo

from ik.config import ArmConfig, load
from teleop_hardware import description as desc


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
        self.robot = placo.RobotWrapper(str(desc.URDF_PATH), placo.Flags.ignore_collisions)
        m = self.config.limit_margin
        limits = [self.robot.get_joint_limits(name) for name in desc.ARM_JOINTS]
        self.lower_limits = np.array([lo + m for lo, _ in limits])
        self.upper_limits = np.array([hi - m for _, hi in limits])
        self._found_lower = self._found_upper = None
        self._apply_limits(self.lower_limits, self.upper_limits)
        for name, v in zip(desc.ARM_JOINTS, self.config.max_velocity):
            self.robot.set_velocity_limit(name, float(v))
        for leg in desc.LEGS:
            for j, v in desc.LEG_STANDING.items():
                self.robot.set_joint(f"{leg}_{j}", v)
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.mask_fbase(True)
        for name in desc.leg_joint_names() + [desc.GRIPPER_JOINT]:
            self.solver.mask_dof(name)
        self.solver.enable_joint_limits(True)
        self.solver.dt = self.config.dt
        self.robot.update_kinematics()
        self.frame_task = self.solver.add_frame_task(desc.TOOL_FRAME, self.robot.get_T_world_frame(desc.TOOL_FRAME))
        self.frame_task.configure("tool", "soft", float(cfg["position_weight"]), float(cfg["orientation_weight"]))
        self.posture = self.solver.add_joints_task()
        self.posture.set_joints({n: float(v) for n, v in zip(desc.ARM_JOINTS, desc.ARM_READY)})
        self.posture.configure("posture", "soft", float(cfg["posture_weight"]))
        self.regularization = self.solver.add_regularization_task(float(cfg["regularization"]))
        self._v_offsets = [self.robot.get_joint_v_offset(n) for n in desc.ARM_JOINTS]
        self.manipulability = 1.0
        self.set_q(desc.ARM_STOW)

    # -- state -----------------------------------------------------------------------
    def set_q(self, q) -> None:
        for name, v in zip(desc.ARM_JOINTS, q):
            self.robot.set_joint(name, float(v))
        self.robot.update_kinematics()
        self._limits_around(self.q())

    def q(self) -> np.ndarray:
        return np.array([self.robot.get_joint(n) for n in desc.ARM_JOINTS])

    def tool_pose(self, q=None) -> np.ndarray:
        """4x4 tool pose in the body frame, at q (or the current state)."""
        if q is not None:
            self.set_q(q)
        return np.array(self.robot.get_T_world_frame(desc.TOOL_FRAME))

    def arm_jacobian(self) -> np.ndarray:
        j = self.robot.frame_jacobian(desc.TOOL_FRAME, "local_world_aligned")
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
        for name, lo, hi in zip(desc.ARM_JOINTS, lower, upper):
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
        """Starting poses for a global solve: shoulder yawed toward the target, arm bent
        a few ways. A local solver from one far seed can stall on a joint limit."""
        x, y = target[0, 3] - 0.292, target[1, 3]
        yaw = float(np.arctan2(y, x)) if np.hypot(x, y) > 0.05 else 0.0
        out = []
        for sh1, el0, wr0 in (
            (-1.0, 2.0, -1.0),
            (-1.6, 1.6, 0.0),
            (-0.5, 1.0, -0.5),
            (-0.6, 2.3, -1.2),
            (-1.4, 2.4, 0.5),
        ):
            out.append(np.array([yaw, sh1, el0, 0.0, wr0, 0.0]))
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
