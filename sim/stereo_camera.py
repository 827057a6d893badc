"""Renders the stereo fisheye pair: cube faces with MuJoCo's renderer, one remap to SBS.

Rendering never holds the physics lock: a snapshot of the state is copied into a
private MjData under the lock (microseconds), and the faces are rendered from that.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from sim.fisheye import FisheyeRemapper, make_lens
from sim.interface import StereoFrame
from sim.model import SimModel, face_camera_name


class StereoFisheyeRenderer:
    """Must be created and used on one thread (it owns an OpenGL context)."""

    def __init__(self, sim: SimModel, eye_size: int = 960):
        self.sim = sim
        rig = sim.rig
        self.lens = make_lens(eye_size, rig.fov_deg)
        self.remapper = FisheyeRemapper(self.lens, rig.face_size)
        n = rig.face_size
        self._renderer = mujoco.Renderer(sim.model, n, n)
        self._data = mujoco.MjData(sim.model)
        self._cameras = []
        for side in ("left", "right"):
            for face in self.remapper.faces:
                cam = mujoco.MjvCamera()
                cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
                cam.fixedcamid = sim.model.camera(face_camera_name(side, face)).id
                self._cameras.append(cam)
        self._atlas = np.zeros((len(self._cameras) * n, n, 3), dtype=np.uint8)
        self._frame_number = 0
        self.last_timing: dict[str, float] = {}

    def load_state(self, data: mujoco.MjData) -> None:
        """Copy the state to render (call with the physics lock held)."""
        d = self._data
        d.time = data.time
        d.qpos[:] = data.qpos
        d.qvel[:] = data.qvel
        if d.mocap_pos.size:
            d.mocap_pos[:] = data.mocap_pos
            d.mocap_quat[:] = data.mocap_quat

    def render(self, capture_time: float | None = None) -> StereoFrame:
        """Render the loaded state; returns the side-by-side frame."""
        t0 = time.perf_counter()
        capture_time = time.time() if capture_time is None else capture_time
        m, d, r = self.sim.model, self._data, self._renderer
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        n = self.sim.rig.face_size
        # Geometry is the same for all faces: build the scene once, then move the camera.
        r.update_scene(d, camera=self._cameras[0])
        for k, cam in enumerate(self._cameras):
            if k:
                mujoco.mjv_updateCamera(m, d, cam, r.scene)
            r.render(out=self._atlas[k * n:(k + 1) * n])
        t1 = time.perf_counter()
        image = self.remapper.remap(self._atlas)
        t2 = time.perf_counter()
        self.last_timing = {"render_ms": (t1 - t0) * 1e3, "remap_ms": (t2 - t1) * 1e3}
        self._frame_number += 1
        return StereoFrame(image=image, frame_number=self._frame_number, capture_time=capture_time,
                           sim_time=float(d.time), lens=self.lens, baseline=self.sim.rig.baseline)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
