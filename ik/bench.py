"""`teleop bench ik`: per-tick IK and ruckig cost, tracking error, peak motion vs limits."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from teleop_core.figures import figure
from teleop_core.stats import percentiles


def scripted_hand(t: float):
    """60 s through the workspace: sweeps, a stretch past the reach, and wrist alignment.
    Returns the hand's displacement and rotation in robot-aligned axes."""
    from ik.rotations import exp_so3

    p = np.array([0.2 * math.sin(0.5 * t), 0.25 * math.sin(0.31 * t), 0.15 * math.sin(0.23 * t)])
    if 20 < t < 28:  # push far forward, beyond reach: the stretched-arm singularity
        p[0] += 0.6 * math.sin(math.pi * (t - 20) / 8)
    r = exp_so3([0.3 * math.sin(0.4 * t), 0.4 * math.sin(0.27 * t), 0.3 * math.sin(0.19 * t)])
    if 40 < t < 48:  # pitch the hand through the wrist's alignment (wr0 near 0 aligns el1 and wr1)
        r = exp_so3([0.0, 0.9 * math.sin(math.pi * (t - 40) / 8), 0.0]) @ r
    return p, r


def xr_sample(t, p_robot, r_robot, grip=True, trigger=0.0):
    """A WebXR controller sample whose pose, converted to robot axes, is (p_robot, r_robot)."""
    from ik.retarget import ControllerSample
    from ik.rotations import XR_TO_ROBOT, matrix_to_quat

    p_xr = XR_TO_ROBOT.T @ np.asarray(p_robot)
    r_xr = XR_TO_ROBOT.T @ r_robot @ XR_TO_ROBOT
    return ControllerSample(t, tuple(p_xr), tuple(matrix_to_quat(r_xr)), grip=grip, trigger=trigger)


def run(quick: bool = False, out_dir: Path | None = None) -> dict:
    from tqdm import tqdm

    from ik.arm_teleop import ArmTeleop
    from ik.solver import ArmIK, rotation_error
    from teleop_hardware import description as desc

    arm = ArmTeleop(q0=desc.ARM_READY)
    fk = ArmIK(arm.config)  # forward kinematics of what the robot receives
    cfg = arm.config
    dt = cfg.dt
    seconds = 15.0 if quick else 60.0
    n = int(seconds / dt)
    ik_ms, ruckig_ms, pos_err, rot_err, ik_err, clamped = [], [], [], [], [], 0
    vs, accs, ts = [], [], []
    # Time the two stages separately on the same pipeline the control loop runs.
    ik_step, joints_update = arm.ik.step, arm.joints.update

    def timed_ik(target, *a, **k):
        t0 = time.perf_counter()
        out = ik_step(target, *a, **k)
        ik_ms.append((time.perf_counter() - t0) * 1e3)
        return out

    def timed_update(target):
        t0 = time.perf_counter()
        out = joints_update(target)
        ruckig_ms.append((time.perf_counter() - t0) * 1e3)
        return out

    arm.ik.step, arm.joints.update = timed_ik, timed_update
    for k in tqdm(range(n), desc="scripted hand", unit="tick", mininterval=0.5):
        t = k * dt
        p, r = scripted_hand(t)
        arm.feed(xr_sample(t, p, r, grip=k > 0))  # the grip is pressed after a first sample without it
        cmd = arm.tick(t)
        if arm._target is not None:
            tool = fk.tool_pose(cmd.q)
            ik_err.append(np.linalg.norm(arm.ik.tool_pose()[:3, 3] - arm._target[:3, 3]) * 1e3)
            pos_err.append(np.linalg.norm(tool[:3, 3] - arm._target[:3, 3]) * 1e3)
            rot_err.append(math.degrees(rotation_error(tool[:3, :3], arm._target[:3, :3])))
            clamped += cmd.clamp is not None
        vs.append(arm.joints.velocity)
        accs.append(arm.joints.acceleration)
        ts.append(t)
    vs, accs = np.asarray(vs), np.asarray(accs)
    jerk = np.diff(accs, axis=0) / dt
    res: dict[str, float] = {"ticks": n, "control_rate_hz": cfg.control_rate_hz}
    for name, vals in (("ik_solve_ms", ik_ms), ("ruckig_update_ms", ruckig_ms)):
        for k, v in percentiles(vals, (50, 99)).items():
            res[f"{name}_{k}"] = v
    # tracking: the smoothed command against the (workspace-clamped) target; ik: the IK alone.
    for name, vals in (("tracking_error_mm", pos_err), ("tracking_error_deg", rot_err), ("ik_error_mm", ik_err)):
        for k, v in percentiles(vals, (50, 95, 99)).items():
            res[f"{name}_{k}"] = v
        res[f"{name}_max"] = float(np.max(vals))
    res["ticks_clamped_to_workspace"] = clamped
    res["peak_velocity_ratio"] = float(np.max(np.abs(vs) / cfg.max_velocity))
    res["peak_acceleration_ratio"] = float(np.max(np.abs(accs) / cfg.max_acceleration))
    res["peak_jerk_ratio"] = float(np.max(np.abs(jerk) / cfg.max_jerk))
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        _plot(out_dir / "ik_bench.png", np.asarray(ts), pos_err, vs / cfg.max_velocity, res)
    return res


def _plot(path, ts, pos_err, v_ratio, res):

    with figure(path, 2, 1, figsize=(10, 6), sharex=True) as (fig, ax):
        ax[0].plot(ts[-len(pos_err) :], pos_err, lw=0.8)
        ax[0].set_ylabel("tool tracking error (mm)")
        ax[0].axvspan(20, 28, color="orange", alpha=0.15, label="stretch past reach")
        ax[0].axvspan(40, 48, color="green", alpha=0.15, label="wrist alignment")
        ax[0].legend(loc="upper right")
        ax[1].plot(ts, np.abs(v_ratio), lw=0.6)
        ax[1].axhline(1.0, color="k", ls="--", lw=0.8)
        ax[1].set_ylabel("|joint velocity| / limit")
        ax[1].set_xlabel("time (s)")
        fig.suptitle(f"IK {res['ik_solve_ms_p50']:.3f} ms p50, ruckig {res['ruckig_update_ms_p50']:.3f} ms p50")
