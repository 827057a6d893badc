"""The hazard label board in the lab: bars of known stroke widths, 1 m from the left eye
where the robot starts, so the picture's readability can be measured in every run.

A label is read by its strokes: a letter's stroke is about a seventh of its height, so a
picture that still shows bars of stroke w apart shows letters about 7 w tall. Each patch
is four line pairs of one stroke width, black on white, side by side in rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The patches' stroke widths, a row each on the board (the smallest on top).
ROWS_MM = ((1.5, 2.0, 2.5, 3.0), (4.0, 5.0, 6.0, 8.0), (10.0, 12.0, 16.0))
STROKES_MM = tuple(s for row in ROWS_MM for s in row)
LETTER_PER_STROKE = 7.0  # a sans letter's height in strokes
PX_PER_MM = 4  # the texture's resolution
PATCH_H_MM = 50.0
GAP_MM = 14.0
PAIRS = 4  # line pairs per patch
#: Where it stands: 1 m from where the left eye is at the robot's start, 35 degrees to the
#: left of straight ahead (out of the arm's way and the robot's path), facing the eye.
EYE_AT_START = np.array([2.47, 7.5315, 0.65])
DISTANCE = 1.0
AZIMUTH_DEG = 35.0


@dataclass(frozen=True)
class Patch:
    """One stroke width's bars, as a rectangle on the board (mm from its top-left)."""

    stroke_mm: float
    x_mm: float
    y_mm: float
    w_mm: float
    h_mm: float


def layout() -> tuple[list[Patch], tuple[float, float]]:
    """The patches in their rows, and the board's size (mm)."""
    patches, rows = [], ROWS_MM
    width = 0.0
    for r, row in enumerate(rows):
        x = GAP_MM
        for s in row:
            w = 2 * PAIRS * s
            patches.append(Patch(s, x, GAP_MM + r * (PATCH_H_MM + GAP_MM), w, PATCH_H_MM))
            x += w + GAP_MM
        width = max(width, x)
    height = GAP_MM + len(rows) * (PATCH_H_MM + GAP_MM)
    return patches, (width, height)


def texture() -> np.ndarray:
    """The board's picture, RGB uint8, PX_PER_MM pixels a millimetre: white, black bars."""
    patches, (w_mm, h_mm) = layout()
    img = np.full((int(h_mm * PX_PER_MM), int(w_mm * PX_PER_MM), 3), 245, np.uint8)
    for p in patches:
        y0, y1 = int(p.y_mm * PX_PER_MM), int((p.y_mm + p.h_mm) * PX_PER_MM)
        for k in range(PAIRS):
            x0 = int((p.x_mm + 2 * k * p.stroke_mm) * PX_PER_MM)
            img[y0:y1, x0 : x0 + int(p.stroke_mm * PX_PER_MM)] = 20
    return img


def pose() -> tuple[np.ndarray, np.ndarray]:
    """The board's centre and rotation (columns: its normal towards the eye, its width
    axis to the right as the eye sees it, and up) in the lab."""
    a = np.deg2rad(AZIMUTH_DEG)
    towards = np.array([np.cos(a), np.sin(a), 0.0])
    centre = EYE_AT_START + DISTANCE * towards
    normal = -towards
    right = np.cross(np.array([0.0, 0.0, 1.0]), normal)  # the eye's right, seen from the eye
    return centre, np.column_stack([normal, right, [0.0, 0.0, 1.0]])


def patch_corners(patch: Patch) -> np.ndarray:
    """The patch's four corners in the lab (m), top-left first, clockwise as seen."""
    _, (w_mm, h_mm) = layout()
    centre, rot = pose()
    right, up = rot[:, 1], rot[:, 2]
    out = []
    for dx, dy in ((0, 0), (patch.w_mm, 0), (patch.w_mm, patch.h_mm), (0, patch.h_mm)):
        u = (patch.x_mm + dx - w_mm / 2) / 1e3
        v = (h_mm / 2 - (patch.y_mm + dy)) / 1e3
        out.append(centre + u * right + v * up)
    return np.array(out)


def add_to(spec, world, contype: int = 0, conaffinity: int = 0) -> None:
    """The board in the lab: a textured quad that only shows (nothing collides with it)."""
    import mujoco

    img = texture()
    h, w = img.shape[:2]
    tex = spec.add_texture(name="label_board_tex", type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
    tex.data = img[::-1].tobytes()  # MuJoCo's rows run bottom-up
    mat = spec.add_material(name="label_board_mat", texrepeat=[1, 1], texuniform=False)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    _, (w_mm, h_mm) = layout()
    hw, hh = w_mm / 2e3, h_mm / 2e3
    mesh = spec.add_mesh(name="label_board_quad", inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    # In the board's frame: x its normal (towards the eye), y its right as seen, z up.
    mesh.uservert = [0, -hw, hh, 0, hw, hh, 0, hw, -hh, 0, -hw, -hh]
    mesh.usertexcoord = [0, 1, 1, 1, 1, 0, 0, 0]
    mesh.userface = [0, 2, 1, 0, 3, 2]
    mesh.userfacetexcoord = [0, 2, 1, 0, 3, 2]
    centre, rot = pose()
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    world.add_geom(
        name="label_board",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="label_board_quad",
        material="label_board_mat",
        pos=centre.tolist(),
        quat=quat.tolist(),
        contype=contype,
        conaffinity=conaffinity,
        group=0,
    )
