"""The mock drug lab of the paper's field test, built into a MuJoCo spec.

An indoor hall of 14 x 15 m with clutter (tables, shelves, barrels), a back room of
6 x 15 m behind an opened door, a storage room behind a closed door, bottles of
"toxic chemical" the gripper can grasp, a waste box to put them in, and a person.
Every object of interest carries a label for perception.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim import label_board

LAB_SIZE = (20.0, 15.0)  # x, y extent in metres
WALL_HEIGHT = 2.5
WALL_THICKNESS = 0.2
ROBOT_START = (2.0, 7.5, 0.0)

# Collision groups: the world collides with everything, the robot's parts not with each other.
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 1
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
# Door panels meet the robot but not the walls their hinges sit against.
DOOR_CONTYPE, DOOR_CONAFFINITY = 4, 2

#: Doors are 1.2 m wide: Spot (0.5 m wide, 1.1 m long) needs room to line up.
DOOR_WIDTH = 1.2
#: Hinge angle of each door when open (0 is closed); the storage door swings inward.
DOOR_OPEN_ANGLE = {"door_back": 1.5, "door_storage": -1.5}

BOTTLE_RADIUS = 0.032
BOTTLE_HALF_HEIGHT = 0.09
BOTTLE_MASS = 0.3
TABLE_HEIGHT = 0.75
WASTE_BOX_INNER = (0.5, 0.5, 0.4)  # inner size x, y, height


@dataclass(frozen=True)
class LabObject:
    """A labelled object: what perception would report (id, label) and where it lives in MuJoCo."""

    id: str
    label: str  # person, bottle, door, waste_box, table, shelf, barrel
    body: str  # MuJoCo body holding it
    hazard: bool = False
    graspable: bool = False


def _rgba(*c):
    return list(c) + ([1.0] if len(c) == 3 else [])


def _static_box(body, name, center, half, rgba):
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=list(center),
        size=list(half),
        rgba=_rgba(*rgba),
        contype=WORLD_CONTYPE,
        conaffinity=WORLD_CONAFFINITY,
    )


def _wall(world, name, x0, y0, x1, y1):
    t = WALL_THICKNESS / 2
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    hx, hy = max(abs(x1 - x0) / 2, t), max(abs(y1 - y0) / 2, t)
    _static_box(world, name, (cx, cy, WALL_HEIGHT / 2), (hx, hy, WALL_HEIGHT / 2), (0.82, 0.80, 0.76))


def _door(spec, world, name, hinge, length_axis, width, open_angle, closed) -> float:
    """A hinged door panel driven by a position actuator (target 0 = closed); returns its
    initial hinge target."""
    body = world.add_body(name=name, pos=[hinge[0], hinge[1], 0.0])
    body.add_joint(
        name=f"{name}_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1], range=[-1.8, 1.8], damping=20.0
    )
    ax = np.asarray(length_axis, float)
    center = ax * width / 2
    half = np.where(np.abs(ax) > 0.5, width / 2 - 0.02, 0.03)
    body.add_geom(
        name=f"{name}_panel",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[center[0], center[1], 1.0],
        size=[half[0], half[1], 0.98],
        rgba=_rgba(0.45, 0.30, 0.18),
        mass=25.0,
        contype=DOOR_CONTYPE,
        conaffinity=DOOR_CONAFFINITY,
    )
    act = spec.add_actuator(name=f"{name}_motor", target=f"{name}_hinge", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_position(kp=800.0, kv=100.0)
    act.forcerange = [-400, 400]
    act.forcelimited = 1
    act.ctrlrange = [-1.8, 1.8]
    return 0.0 if closed else open_angle


def _table(world, name, center, size=(1.6, 0.8)):
    x, y = center
    hx, hy = size[0] / 2, size[1] / 2
    top = TABLE_HEIGHT
    _static_box(world, f"{name}_top", (x, y, top - 0.02), (hx, hy, 0.02), (0.55, 0.57, 0.60))
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        _static_box(
            world,
            f"{name}_leg{i}",
            (x + sx * (hx - 0.04), y + sy * (hy - 0.04), (top - 0.04) / 2),
            (0.025, 0.025, (top - 0.04) / 2),
            (0.3, 0.3, 0.32),
        )


def _shelf(world, name, center, size=(0.4, 1.8), height=1.8):
    x, y = center
    hx, hy = size[0] / 2, size[1] / 2
    _static_box(world, f"{name}_back", (x, y, height / 2), (hx, hy, 0.01 + height / 2 - 0.01), (0.35, 0.25, 0.15))
    for i, z in enumerate((0.4, 0.9, 1.4)):
        _static_box(world, f"{name}_jar{i}", (x, y - hy / 2, z + 0.1), (0.06, 0.06, 0.1), (0.2, 0.5, 0.3))


def _barrel(world, name, center):
    world.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[center[0], center[1], 0.45],
        size=[0.3, 0.45, 0],
        rgba=_rgba(0.15, 0.30, 0.65),
        contype=WORLD_CONTYPE,
        conaffinity=WORLD_CONAFFINITY,
    )


def _bottle(world, name, pos):
    body = world.add_body(name=name, pos=[pos[0], pos[1], pos[2] + BOTTLE_HALF_HEIGHT])
    body.add_freejoint(name=f"{name}_free")
    common = dict(
        contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, condim=4, friction=[1.2, 0.02, 0.002], solref=[0.01, 1.0]
    )
    body.add_geom(
        name=f"{name}_glass",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[BOTTLE_RADIUS, BOTTLE_HALF_HEIGHT, 0],
        mass=BOTTLE_MASS,
        rgba=_rgba(0.95, 0.45, 0.05),
        **common,
    )
    body.add_geom(
        name=f"{name}_cap",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        pos=[0, 0, BOTTLE_HALF_HEIGHT + 0.015],
        size=[0.014, 0.015, 0],
        mass=0.01,
        rgba=_rgba(0.9, 0.9, 0.1),
        **common,
    )


def _waste_box(world, name, center):
    body = world.add_body(name=name, pos=[center[0], center[1], 0.0])
    ix, iy, h = WASTE_BOX_INNER
    t = 0.02
    col = (0.1, 0.45, 0.15)
    _static_box(body, f"{name}_floor", (0, 0, t / 2), (ix / 2 + t, iy / 2 + t, t / 2), col)
    _static_box(body, f"{name}_wall_n", (0, iy / 2 + t / 2, h / 2), (ix / 2 + t, t / 2, h / 2), col)
    _static_box(body, f"{name}_wall_s", (0, -iy / 2 - t / 2, h / 2), (ix / 2 + t, t / 2, h / 2), col)
    _static_box(body, f"{name}_wall_e", (ix / 2 + t / 2, 0, h / 2), (t / 2, iy / 2, h / 2), col)
    _static_box(body, f"{name}_wall_w", (-ix / 2 - t / 2, 0, h / 2), (t / 2, iy / 2, h / 2), col)


def _person(world, name, center, yaw):
    body = world.add_body(name=name, pos=[center[0], center[1], 0.0], quat=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    skin, cloth = (0.85, 0.65, 0.5), (0.25, 0.25, 0.35)
    kw = dict(contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    for side in (-1, 1):
        body.add_geom(
            name=f"{name}_leg{side}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, side * 0.1, 0.08, 0, side * 0.1, 0.85],
            size=[0.07, 0, 0],
            rgba=_rgba(*cloth),
            **kw,
        )
        body.add_geom(
            name=f"{name}_arm{side}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, side * 0.24, 0.8, 0.05, side * 0.26, 1.38],
            size=[0.05, 0, 0],
            rgba=_rgba(*skin),
            **kw,
        )
    body.add_geom(
        name=f"{name}_torso",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0, 0, 0.95, 0, 0, 1.4],
        size=[0.17, 0, 0],
        rgba=_rgba(0.7, 0.1, 0.1),
        **kw,
    )
    body.add_geom(
        name=f"{name}_head",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        pos=[0, 0, 1.68],
        size=[0.12, 0, 0],
        rgba=_rgba(*skin),
        **kw,
    )


def _add_shell(spec: mujoco.MjSpec) -> None:
    """The floor, the ceiling and the one light besides the headlight."""
    world = spec.worldbody
    tex = spec.add_texture(
        name="floor_tex",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=256,
        height=256,
        rgb1=[0.62, 0.62, 0.60],
        rgb2=[0.52, 0.52, 0.50],
    )
    mat = spec.add_material(name="floor_mat", texrepeat=[20, 15], texuniform=False)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    lx, ly = LAB_SIZE
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[lx / 2, ly / 2, 0],
        size=[lx / 2 + 1, ly / 2 + 1, 2.0],
        material="floor_mat",
        contype=WORLD_CONTYPE,
        conaffinity=WORLD_CONAFFINITY,
    )
    world.add_geom(
        name="ceiling",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[lx / 2, ly / 2, WALL_HEIGHT + 0.05],
        size=[lx / 2, ly / 2, 0.05],
        rgba=[0.9, 0.9, 0.88, 1],
        contype=0,
        conaffinity=0,
    )
    world.add_light(
        name="sun",
        pos=[lx / 2, ly / 2, 6],
        dir=[0.2, 0.1, -1],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        diffuse=[0.6, 0.6, 0.6],
        castshadow=False,
    )
    # One light besides the headlight: every extra light costs the CPU renderer per vertex.


def add_lab(spec: mujoco.MjSpec) -> tuple[list[LabObject], dict[str, float]]:
    """Adds the lab to the spec; returns its labelled objects and the initial door targets."""
    _add_shell(spec)
    world = spec.worldbody
    lx, ly = LAB_SIZE

    # Outer walls, the partition to the back room (door gap y 6.4..7.6) and the storage room.
    _wall(world, "wall_south", 0, 0, lx, 0)
    _wall(world, "wall_north", 0, ly, lx, ly)
    _wall(world, "wall_west", 0, 0, 0, ly)
    _wall(world, "wall_east", lx, 0, lx, ly)
    _wall(world, "partition_a", 14, 0, 14, 6.4)
    _wall(world, "partition_b", 14, 7.6, 14, ly)
    _wall(world, "storage_wall_a", 0, 11, 2.0, 11)
    _wall(world, "storage_wall_b", 2.0 + DOOR_WIDTH, 11, 4.0, 11)
    _wall(world, "storage_wall_c", 4.0, 11, 4.0, ly)

    doors = {
        "door_back": _door(
            spec, world, "door_back", (14.0, 7.6), (0, -1, 0), DOOR_WIDTH, DOOR_OPEN_ANGLE["door_back"], closed=False
        ),
        "door_storage": _door(
            spec,
            world,
            "door_storage",
            (2.0, 11.0),
            (1, 0, 0),
            DOOR_WIDTH,
            DOOR_OPEN_ANGLE["door_storage"],
            closed=True,
        ),
    }

    _table(world, "table_1", (6.0, 4.0))
    _table(world, "table_2", (10.0, 10.5))
    _table(world, "table_3", (17.5, 3.0))
    _shelf(world, "shelf_1", (0.4, 4.5))
    _shelf(world, "shelf_2", (12.0, 14.6), size=(1.8, 0.4))
    for i, c in enumerate(((8.0, 13.2), (8.7, 13.5), (3.0, 1.0), (16.5, 12.5), (19.2, 14.2))):
        _barrel(world, f"barrel_{i + 1}", c)

    _bottle(world, "bottle_1", (6.0, 4.0 + 0.25, TABLE_HEIGHT))
    _bottle(world, "bottle_2", (17.5 - 0.55, 3.0 + 0.2, TABLE_HEIGHT))
    _waste_box(world, "waste_box", (5.0, 7.5 - 1.6))
    _person(world, "person_1", (18.0, 9.0), np.pi)
    label_board.add_to(spec, world)  # the readability probe's bars, in view at the start

    objects = [
        LabObject("bottle_1", "bottle", "bottle_1", hazard=True, graspable=True),
        LabObject("bottle_2", "bottle", "bottle_2", hazard=True, graspable=True),
        LabObject("person_1", "person", "person_1", hazard=True),
        LabObject("waste_box", "waste_box", "waste_box"),
        LabObject("door_back", "door", "door_back"),
        LabObject("door_storage", "door", "door_storage"),
    ]
    return objects, doors
