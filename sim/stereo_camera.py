"""Renders the stereo fisheye pair: the windows of the cube faces both eyes need into
one atlas with MuJoCo's renderer, then one remap to side by side.

Rendering never holds the physics lock: a snapshot of the state is copied into a
private MjData under the lock (microseconds), and the faces are rendered from that.
The scene is built once per frame; each window only moves the camera, sets an
off-axis frustum and a viewport; the whole atlas is read back once.
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np

from sim.fisheye import FisheyeRemapper, make_lens
from sim.model import SimModel, face_camera_name
from teleop_hardware.camera import StereoFrame

SIDES = ("left", "right")


def matched_face_size(eye_size: int, fov_deg: float, most: int) -> int:
    """The cube faces as fine as the fisheye samples them at its centre, and no finer: an
    equidistant lens spreads eye_size/fov pixels over a radian there, a face size/2, in
    steps of 4 px (half faces share a block); at most `most` (the model's offscreen
    buffer). Finer faces cost the CPU rasteriser their square for detail the remap
    throws away."""
    return max(16, min(most, 4 * round(2 * eye_size / math.radians(fov_deg) / 4)))


class StereoFisheyeRenderer:
    """Must be created and used on one thread (it owns an OpenGL context)."""

    def __init__(self, sim: SimModel, eye_size: int = 960, projection: str = "fisheye"):
        self.sim = sim
        m = sim.model
        rig = sim.rig
        self.lens = make_lens(eye_size, rig.fov_deg)
        self.face_size = matched_face_size(eye_size, rig.fov_deg, rig.face_size)
        self.projection = projection  # "vr180": the equirect eye, in the same remap
        self.remapper = FisheyeRemapper(self.lens, self.face_size, projection=projection)
        h, w = self.remapper.atlas_shape
        if h > m.vis.global_.offheight or w > m.vis.global_.offwidth:
            raise ValueError(
                f"the model's offscreen buffer ({m.vis.global_.offwidth}x{m.vis.global_.offheight}) "
                f"is smaller than the face atlas ({w}x{h})"
            )
        self._gl = mujoco.GLContext(w, h)
        self._gl.make_current()
        self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(m, maxgeom=2000)
        self._option = mujoco.MjvOption()
        self._data = mujoco.MjData(m)
        self._windows = []
        for win in self.remapper.windows:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = m.camera(face_camera_name(SIDES[win.eye], win.face)).id
            self._windows.append((win, cam, mujoco.MjrRect(win.vx, win.vy, win.vw, win.vh)))
        self._atlas = np.zeros((h, w, 3), dtype=np.uint8)
        self._full = mujoco.MjrRect(0, 0, w, h)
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
        m, d, scn = self.sim.model, self._data, self._scene
        self._gl.make_current()
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        mujoco.mjv_updateScene(m, d, self._option, None, self._windows[0][1], mujoco.mjtCatBit.mjCAT_ALL, scn)
        for k, (win, cam, rect) in enumerate(self._windows):
            if k:
                mujoco.mjv_updateCamera(m, d, cam, scn)
            for gc in scn.camera:  # mono rendering uses the average of the two: set both
                near = gc.frustum_near  # a 90-degree face spans +-near at the near plane
                gc.frustum_center = near * (win.x0 + win.x1) / 2
                gc.frustum_width = near * (win.x1 - win.x0) / 2
                gc.frustum_bottom = near * win.y0
                gc.frustum_top = near * win.y1
            mujoco.mjr_render(rect, scn, self._con)
        mujoco.mjr_readPixels(self._atlas, None, self._full, self._con)
        t1 = time.perf_counter()
        image = self.remapper.remap(self._atlas)
        t2 = time.perf_counter()
        self.last_timing = {"render_ms": (t1 - t0) * 1e3, "remap_ms": (t2 - t1) * 1e3}
        self._frame_number += 1
        return StereoFrame(
            image=image,
            frame_number=self._frame_number,
            capture_time=capture_time,
            sim_time=float(d.time),
            lens=self.lens,
            baseline=self.sim.rig.baseline,
            mount=self.sim.rig.camera_mount(),
            timing=dict(self.last_timing),
            projection=self.projection,
        )

    @property
    def atlas(self) -> np.ndarray:
        return self._atlas

    def close(self) -> None:
        if self._gl is not None:
            self._con.free()
            self._gl.free()
            self._gl = None
