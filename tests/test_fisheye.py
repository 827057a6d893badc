"""The stereo fisheye: rays land at r = f * theta on the rendered image, with parallax."""

import math

import mujoco
import numpy as np
import pytest

from sim.fisheye import FACES, atlas_layout, build_remap, make_lens, pixel_directions, project_direction
from sim.model import CameraRigConfig, SimModel, build_spec, initial_state
from sim.stereo_camera import StereoFisheyeRenderer

EYE = 480


def test_lens_model_is_equidistant():
    lens = make_lens(960, 180.0)
    assert lens.focal == pytest.approx(480 / (math.pi / 2))
    dirs, inside = pixel_directions(lens)
    # The pixel at radius r from the centre looks theta = r / f off the axis.
    v = int(lens.cy)
    for u in (480, 600, 700, 900):
        r = math.hypot(u - lens.cx, v - lens.cy)
        assert math.degrees(math.acos(dirs[v, u, 0])) == pytest.approx(math.degrees(r / lens.focal), abs=1e-9)
    assert inside[v, 959] and not inside[0, 0]


def test_cube_faces_are_right_handed_cameras():
    for face in FACES:
        assert np.linalg.det(face.rotation) == pytest.approx(1.0)


@pytest.mark.parametrize("fov,blocks", [(190.0, 5), (180.0, 3), (120.0, 3)])
def test_remap_covers_the_whole_image_circle(fov, blocks):
    """Every pixel in the lens circle samples a rendered window of its own eye; up to
    180 degrees the side faces are half faces (three blocks per eye, not five)."""
    lens = make_lens(200, fov)
    mx, my, windows = build_remap(lens, 64)
    _, (atlas_h, atlas_w) = atlas_layout(fov, 64)
    assert atlas_h == 2 * blocks * 64 and atlas_w == 64
    _, inside = pixel_directions(lens)
    for eye in (0, 1):
        x, y = mx[:, eye * 200 : (eye + 1) * 200][inside], my[:, eye * 200 : (eye + 1) * 200][inside]
        mine = [w for w in windows if w.eye == eye]
        in_some = np.zeros(x.shape, bool)
        for w in mine:
            in_some |= (x >= w.vx) & (x <= w.vx + w.vw - 1) & (y >= w.vy) & (y <= w.vy + w.vh - 1)
        assert in_some.all()
    # The windows never overlap.
    cover = np.zeros((atlas_h, atlas_w), int)
    for w in windows:
        cover[w.vy : w.vy + w.vh, w.vx : w.vx + w.vw] += 1
    assert cover.max() == 1


def _scene_with_markers(points):
    """The robot without the lab, plus small red spheres at world points."""
    rig = CameraRigConfig(face_size=400)
    spec, objects, doors = build_spec(rig, with_lab=False)
    spec.add_material(name="marker", rgba=[1, 0, 0, 1], emission=1.0, specular=0.0, shininess=0.0)
    for i, p in enumerate(points):
        spec.worldbody.add_geom(
            name=f"marker{i}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            pos=list(p),
            size=[0.05, 0, 0],
            material="marker",
            contype=0,
            conaffinity=0,
        )
    sim = SimModel(model=spec.compile(), objects=objects, door_targets=doors, rig=rig)
    data = mujoco.MjData(sim.model)
    initial_state(sim, data, base_pose=(0.0, 0.0, 0.0))
    return sim, data


def _eye_world(sim, data, side):
    return data.site(f"eye_{side}").xpos.copy()


def _red_centroids(image):
    """Centroid of red pixels, per eye."""
    out = []
    for half in (image[:, :EYE], image[:, EYE:]):
        mask = (half[..., 0] > 150) & (half[..., 1] < 60) & (half[..., 2] < 60)
        assert mask.sum() > 3, "marker not visible"
        v, u = np.nonzero(mask)
        out.append((u.mean(), v.mean()))
    return out


@pytest.mark.parametrize(
    "theta_deg,phi_deg", [(0, 0), (30, 0), (60, -45), (80, -90), (85, -120), (45, 180), (70, 0), (88, 0)]
)
def test_marker_lands_at_f_theta(theta_deg, phi_deg):
    """A sphere theta off the optical axis appears at radius f * theta, within a pixel."""
    rig = CameraRigConfig(face_size=400)
    dist = 2.0
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    # Direction in the eye frame (x forward, y left, z up); phi measured in the image (u right, v down).
    d = np.array([math.cos(th), -math.sin(th) * math.cos(ph), -math.sin(th) * math.sin(ph)])
    left_eye = np.array([0.0, 0.0, 0.46]) + rig.eye_position("left")
    sim, data = _scene_with_markers([left_eye + dist * d])
    r = StereoFisheyeRenderer(sim, eye_size=EYE)
    try:
        r.load_state(data)
        frame = r.render()
        (ul, vl), (ur, vr) = _red_centroids(frame.image)
        lens = frame.lens
        radius = math.hypot(ul - lens.cx, vl - lens.cy)
        assert radius == pytest.approx(lens.focal * th, abs=1.0)
        u_exp, v_exp = project_direction(lens, d)
        assert math.hypot(ul - u_exp, vl - v_exp) < 1.0
        # The right eye sees the same point from 63 mm to the right.
        right = left_eye + dist * d - (np.array([0.0, 0.0, 0.46]) + rig.eye_position("right"))
        u_r, v_r = project_direction(lens, right)
        assert math.hypot(ur - u_r, vr - v_r) < 1.0
    finally:
        r.close()


def test_left_and_right_differ_by_the_baseline_parallax():
    rig = CameraRigConfig(face_size=400)
    mid = np.array([0.0, 0.0, 0.46]) + np.asarray(rig.mount)
    near = mid + np.array([0.6, 0.0, 0.0])  # straight ahead, 0.6 m
    sim, data = _scene_with_markers([near])
    r = StereoFisheyeRenderer(sim, eye_size=EYE)
    try:
        r.load_state(data)
        (ul, _), (ur, _) = _red_centroids(r.render().image)
    finally:
        r.close()
    lens = make_lens(EYE, rig.fov_deg)
    # Each eye sees the point atan(b/2 / 0.6) off its axis, to the inside.
    expected = 2 * lens.focal * math.atan(rig.baseline / 2 / 0.6)
    assert (ul - ur) == pytest.approx(expected, abs=1.0)
    assert ul > ur, "the left eye sees a near point to its right, the right eye to its left"


@pytest.mark.parametrize("theta_deg,phi_deg", [(0, 0), (40, 30), (75, 200), (85, -60)])
def test_the_renderer_makes_vr180_in_the_same_remap(theta_deg, phi_deg):
    """Asked for VR180 (a headset's media layer), the faces are remapped straight to the
    equirect eye: a sphere lands at its longitude and latitude, within a pixel."""
    rig = CameraRigConfig(face_size=400)
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    d = np.array([math.cos(th), -math.sin(th) * math.cos(ph), -math.sin(th) * math.sin(ph)])
    left_eye = np.array([0.0, 0.0, 0.46]) + rig.eye_position("left")
    sim, data = _scene_with_markers([left_eye + 2.0 * d])
    r = StereoFisheyeRenderer(sim, eye_size=EYE, projection="vr180")
    try:
        r.load_state(data)
        frame = r.render()
        assert frame.projection == "vr180" and frame.image.shape == (EYE, 2 * EYE, 3)
        (ul, vl), _ = _red_centroids(frame.image)
        f, c = EYE / math.pi, (EYE - 1) / 2
        lon, lat = math.atan2(-d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1]))
        assert math.hypot(ul - (c + f * lon), vl - (c - f * lat)) < 1.0, (ul, vl, c + f * lon, c - f * lat)
    finally:
        r.close()
