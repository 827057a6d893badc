"""Perception in sim: what a detector and a lidar would report, from ground truth.

Objects: a labelled lab object is detected when it is within range of the stereo
cameras, inside their field of view, and not hidden behind anything (a ray from the
camera reaches it). The local grid: a 360-degree fan of rays at two heights
(`mujoco.mj_multiRay`, the robot's own geoms left out), cells along each ray free,
the cell hit occupied, the rest unknown.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sim.model import ROBOT_GEOM_GROUP
from teleop_hardware.robot import DetectedObject, LocalGrid, PerceptionEvent

#: Geom groups the rays see: everything but the robot.
RAY_GROUPS = np.array([0 if g == ROBOT_GEOM_GROUP else 1 for g in range(6)], np.uint8)


class SimPerception:
    """What a detector and a lidar would report in the sim, from ground truth and ray casts."""

    def __init__(
        self,
        robot,
        detect_range: float = 5.0,
        fov_deg: float = 150.0,
        scan_range: float = 10.0,
        rays: int = 720,
        heights=(0.3, 0.65),
        resolution: float = 0.1,
        grid_size: float = 20.0,
    ):
        self.robot = robot
        self.detect_range = detect_range
        self.half_fov = math.radians(fov_deg) / 2
        self.scan_range = scan_range
        self.heights = heights
        self.resolution = resolution
        self.grid_size = grid_size
        a = np.linspace(-math.pi, math.pi, rays, endpoint=False)
        self._dirs = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
        self._data = mujoco.MjData(robot.model)
        m = robot.model
        self._object_geoms = {}
        for obj in robot.objects:
            body = m.body(obj.body).id
            self._object_geoms[obj.id] = {g for g in range(m.ngeom) if m.geom_bodyid[g] == body}
        self._eye_site = m.site("eye_left").id

    def _snapshot(self) -> None:
        """Copy the physics state so ray casts never hold the physics lock for long."""
        with self.robot.lock:
            self._data.qpos[:] = self.robot.data.qpos
            self._data.time = self.robot.data.time
        mujoco.mj_kinematics(self.robot.model, self._data)
        mujoco.mj_collision(self.robot.model, self._data)  # updates the bounding data rays use

    def perceive(self) -> PerceptionEvent:
        self._snapshot()
        m, d = self.robot.model, self._data
        pose = np.array([d.qpos[m.jnt_qposadr[m.joint(j).id]] for j in ("base_x", "base_y", "base_yaw")])
        return PerceptionEvent(time=float(d.time), pose=pose, objects=self._detect(pose), grid=self._scan(pose))

    # -- objects ---------------------------------------------------------------------
    def _detect(self, pose) -> list[DetectedObject]:
        m, d = self.robot.model, self._data
        eye = d.site_xpos[self._eye_site].copy()
        yaw = pose[2]
        forward = np.array([math.cos(yaw), math.sin(yaw)])
        out = []
        for obj in self.robot.objects:
            p = d.xpos[m.body(obj.body).id].copy()
            if obj.label == "door":  # a door is seen at the middle of its opening
                p = self._door_centre(obj)
            aim = p.copy()
            if obj.label in ("person",):
                aim = p + [0, 0, 1.2]
            elif obj.label == "waste_box":
                aim = p + [0, 0, 0.3]
            v = aim - eye
            dist = float(np.linalg.norm(v))
            flat = v[:2] / max(1e-9, np.linalg.norm(v[:2]))
            if dist > self.detect_range or math.acos(float(np.clip(flat @ forward, -1, 1))) > self.half_fov:
                continue
            if not self._line_of_sight(eye, v, dist, obj.id):
                continue
            extra = {}
            if obj.label == "door":
                hinge = d.qpos[m.jnt_qposadr[m.joint(f"{obj.body}_hinge").id]]
                extra["open"] = bool(abs(hinge) > 0.6)
            out.append(DetectedObject(obj.id, obj.label, p, extra))
        return out

    def _door_centre(self, obj) -> np.ndarray:
        m, d = self.robot.model, self._data
        body = m.body(obj.body).id
        hinge = d.xpos[body].copy()
        # The panel's closed position: half a door width along its length axis from the hinge.
        geom = next(iter(self._object_geoms[obj.id]))
        closed_offset = m.geom_pos[geom][:2]
        return np.array([hinge[0] + closed_offset[0], hinge[1] + closed_offset[1], 1.0])

    def _line_of_sight(self, eye, v, dist, object_id) -> bool:
        m, d = self.robot.model, self._data
        geomid = np.array([-1], np.int32)
        unit = v / dist
        hit = mujoco.mj_ray(m, d, eye, unit, RAY_GROUPS, 1, -1, geomid)
        if hit < 0 or hit >= dist - 0.05:
            return True
        return int(geomid[0]) in self._object_geoms.get(object_id, set())

    # -- local grid ------------------------------------------------------------------
    def _scan(self, pose) -> LocalGrid:
        """All rays at once: a loop over 1440 rays in Python held the interpreter's lock
        160-190 ms a scan, five scans a second, and the server's network thread waited
        behind it. A cell any ray passed is free, a cell any ray ended on is occupied
        (whatever the order), the rest unknown."""
        m, d = self.robot.model, self._data
        res, size = self.resolution, self.grid_size
        n = int(round(size / res))
        x0 = math.floor((pose[0] - size / 2) / res) * res
        y0 = math.floor((pose[1] - size / 2) / res) * res
        cells = np.full((n, n), -1, np.int8)
        nray = len(self._dirs)
        steps = np.arange(0.0, self.scan_range, res / 2)
        free, occupied = np.zeros((n, n), bool), np.zeros((n, n), bool)
        for h in self.heights:
            origin = np.array([pose[0], pose[1], h])
            dist = np.zeros(nray)
            geomid = np.zeros(nray, np.int32)
            mujoco.mj_multiRay(m, d, origin, self._dirs.ravel(), RAY_GROUPS, 1, -1, geomid, dist, nray, self.scan_range)
            hit = (dist >= 0) & (dist <= self.scan_range)
            reach = np.where(hit, dist, self.scan_range)
            along = steps[None, :] < reach[:, None]  # the samples short of where each ray ended
            xs = origin[0] + self._dirs[:, 0:1] * steps[None, :]
            ys = origin[1] + self._dirs[:, 1:2] * steps[None, :]
            c = np.floor((xs - x0) / res).astype(int)
            r = np.floor((ys - y0) / res).astype(int)
            ok = along & (r >= 0) & (r < n) & (c >= 0) & (c < n)
            free[r[ok], c[ok]] = True
            hx = origin[0] + self._dirs[hit, 0] * reach[hit]
            hy = origin[1] + self._dirs[hit, 1] * reach[hit]
            hc, hr = ((hx - x0) // res).astype(int), ((hy - y0) // res).astype(int)
            inside = (hr >= 0) & (hr < n) & (hc >= 0) & (hc < n)
            occupied[hr[inside], hc[inside]] = True
        cells[free] = 0
        cells[occupied] = 100
        return LocalGrid(float(x0), float(y0), res, cells)
