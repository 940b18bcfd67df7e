"""Arenas (floor + furniture) and props (bottle, rod, container) as dm_control ``mjcf`` models.

Task-relevant furniture (``table_a``, ``table_b``) are static bodies whose pose the task sets
per episode through ``model.body_pos``/``body_quat`` (static bodies are re-read by MuJoCo's
kinematics every step), so an arbitrary global yaw moves them with the rest of the layout.
Decorative furniture stays where the arena puts it, away from the workspace, unless the session's
scenery mode (``tasks.base.Scenery``) moves the floor and the decorative furniture
(:func:`scenery_geoms`).
"""

from __future__ import annotations

from dataclasses import dataclass

from dm_control import mjcf

from hclm_lerobot.errors import ConfigError

ARENAS = ("kitchen", "warehouse")
PROPS = ("bottle", "rod", "container")
TASK_TABLES = ("table_a", "table_b")
OBSTACLE_BODY = "obstacle"  # a mocap cylinder the perturbations can drop into a base's path
OBSTACLE_HALF_HEIGHT_M = 0.3
# A visual-only disc (no contacts, no mass) a task lays on a table to show where a prop goes; it is
# parked under the floor, out of every camera's view, when no task uses it.
TARGET_MARK_BODY = "target_mark"
TARGET_MARK_RADIUS_M = 0.05
TARGET_MARK_HALF_THICKNESS_M = 0.001
TARGET_MARK_RGBA = (0.95, 0.85, 0.1, 1.0)
TARGET_MARK_PARKED_POS_M = (6.0, -7.0, -1.0)

# Prop dimensions [m] and masses [kg].
BOTTLE_RADIUS_M = 0.028
BOTTLE_HALF_HEIGHT_M = 0.09
BOTTLE_MASS_KG = 0.25
ROD_HALF_LENGTH_M = 0.45
ROD_RADIUS_M = 0.018
ROD_MASS_KG = 0.8
CONTAINER_HALF_INNER_M = 0.065
CONTAINER_HALF_HEIGHT_M = 0.07
CONTAINER_WALL_M = 0.006
CONTAINER_MASS_KG = 0.25
# A vertical handle bar on the container's -x side (grasped like a bottle).
CONTAINER_HANDLE_RADIUS_M = 0.012
CONTAINER_HANDLE_HALF_HEIGHT_M = 0.045
CONTAINER_HANDLE_OFFSET_M = 0.11  # handle axis to container centre, along -x
# The handle's contacts (only the fingers touch it) use a 2 ms time constant (= 2 × the 1 ms physics
# step, the stiffest MuJoCo integrates stably; with a longer step MuJoCo's refsafe clamps τ to 2 dt)
# and the pads' impedance, winning the mix (solmix). With the default mix (≈ 12 ms) a held container
# crept out of a jittering grip at ≈ 1 mm/s, far inside the friction cone (soft-contact creep:
# slip ∝ τ); with 2 ms, 0.10 mm/s (docs/RESULTS.md §3.13; tests/test_grasp_creep.py).
CONTAINER_HANDLE_SOLREF = (0.002, 1.0)
CONTAINER_HANDLE_SOLIMP = (0.95, 0.99, 0.001)
CONTAINER_HANDLE_SOLMIX = 1000.0
TABLE_HEIGHT_M = 0.36
TABLE_RADIUS_M = 0.28  # round tables: their footprint is exactly the MPC's circular barrier
PROP_FRICTION = (1.2, 0.02, 0.001)
# The floor plane's third size: the spacing of the grid of quads it is drawn with (rendering only;
# collisions treat a plane as infinite). The lights are directional, so a coarse grid shades the
# same and costs a software rasteriser far fewer vertices than a 10 cm one.
FLOOR_RENDER_GRID_M = 1.0
# Contype/conaffinity of props: touch the floor, furniture, trunks (bit 1) and arms (bit 2).
PROP_CONTYPE, PROP_CONAFFINITY = 3, 1
# Floor and furniture are touched by the world (bit 1) and the arms (value 4, sim.robot.ARM_BIT);
# the tables also by the props (bit 2).
STATIC_CONAFFINITY, TABLE_CONAFFINITY = 1 | 4, 1 | 2 | 4


@dataclass(frozen=True)
class ArenaSpec:
    name: str
    floor_rgb1: tuple[float, float, float]
    floor_rgb2: tuple[float, float, float]
    decor: tuple[tuple[str, tuple[float, float, float], tuple[float, float, float], tuple[float, ...]], ...]


# (name, centre xyz [m], half sizes [m], rgba) of the decorative boxes, far from the workspace.
_KITCHEN = ArenaSpec(
    "kitchen",
    (0.80, 0.75, 0.65),
    (0.70, 0.64, 0.55),
    (
        ("counter_back", (0.0, 4.2, 0.45), (3.0, 0.3, 0.45), (0.85, 0.85, 0.82, 1)),
        ("upper_cabinets", (0.0, 4.3, 1.7), (3.0, 0.2, 0.35), (0.6, 0.45, 0.3, 1)),
        ("fridge", (3.6, 4.0, 0.9), (0.4, 0.4, 0.9), (0.9, 0.9, 0.92, 1)),
        ("island", (-3.6, -3.6, 0.45), (0.8, 0.5, 0.45), (0.55, 0.4, 0.28, 1)),
        ("wall_n", (0.0, 4.6, 1.3), (5.0, 0.05, 1.3), (0.93, 0.91, 0.86, 1)),
    ),
)
_WAREHOUSE = ArenaSpec(
    "warehouse",
    (0.45, 0.45, 0.47),
    (0.40, 0.40, 0.42),
    (
        ("shelf_1", (-4.0, 4.0, 1.0), (1.5, 0.4, 1.0), (0.2, 0.35, 0.7, 1)),
        ("shelf_2", (0.0, 4.2, 1.0), (1.5, 0.4, 1.0), (0.2, 0.35, 0.7, 1)),
        ("shelf_3", (4.0, 4.0, 1.0), (1.5, 0.4, 1.0), (0.2, 0.35, 0.7, 1)),
        ("pallet_1", (-4.0, -3.8, 0.3), (0.6, 0.5, 0.3), (0.62, 0.48, 0.3, 1)),
        ("pallet_2", (4.0, -3.8, 0.45), (0.6, 0.5, 0.45), (0.62, 0.48, 0.3, 1)),
    ),
)
_ARENA_SPECS = {"kitchen": _KITCHEN, "warehouse": _WAREHOUSE}


def check_arena_name(name: str) -> str:
    if name not in _ARENA_SPECS:
        raise ConfigError(f"unknown arena {name!r}; choose one of {ARENAS}")
    return name


def scenery_geoms(name: str) -> tuple[str, ...]:
    """The geoms a wrist camera sees around the task: the floor and the decorative furniture
    (the light is directional and straight down, and the sky a vertical gradient: both look the
    same under any yaw)."""
    return ("floor", *(decor[0] for decor in _ARENA_SPECS[check_arena_name(name)].decor))


def build_arena(name: str, offscreen_hw: tuple[int, int] = (480, 640)) -> mjcf.RootElement:
    """The arena's MJCF root: lights, floor, decorative and task furniture; shadows off."""
    spec = _ARENA_SPECS[check_arena_name(name)]
    root = mjcf.RootElement(model=f"hclm_{name}")
    root.visual.quality.shadowsize = 0
    root.visual.get_children("global").offheight = offscreen_hw[0]
    root.visual.get_children("global").offwidth = offscreen_hw[1]
    root.visual.headlight.ambient = [0.45, 0.45, 0.45]
    root.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    root.asset.add(
        "texture", name="floor_tex", type="2d", builtin="checker", rgb1=spec.floor_rgb1, rgb2=spec.floor_rgb2,
        width=256, height=256,
    )
    root.asset.add("material", name="floor_mat", texture="floor_tex", texrepeat=[10, 10], reflectance=0.0)
    root.asset.add("texture", name="sky", type="skybox", builtin="gradient", rgb1=[0.6, 0.7, 0.8], rgb2=[0.2, 0.25, 0.3], width=64, height=64)
    root.worldbody.add("light", name="sun", pos=[0, 0, 6], dir=[0, 0, -1], directional="true", castshadow="false", diffuse=[0.6, 0.6, 0.6])
    root.worldbody.add("geom", name="floor", type="plane", size=[12, 12, FLOOR_RENDER_GRID_M], material="floor_mat", friction=[1.0, 0.02, 0.001],
                       conaffinity=STATIC_CONAFFINITY)
    for decor_name, pos, half, rgba in spec.decor:
        root.worldbody.add("geom", name=decor_name, type="box", pos=pos, size=half, rgba=rgba, conaffinity=STATIC_CONAFFINITY)
    table_rgba = (0.62, 0.5, 0.36, 1) if name == "kitchen" else (0.55, 0.45, 0.3, 1)
    for table in TASK_TABLES:
        body = root.worldbody.add("body", name=table, pos=[0, 0, 0])
        body.add(
            "geom", name=f"{table}_top", type="cylinder", pos=[0, 0, TABLE_HEIGHT_M / 2],
            size=[TABLE_RADIUS_M, TABLE_HEIGHT_M / 2], rgba=table_rgba, contype=1, conaffinity=TABLE_CONAFFINITY,
        )
    obstacle = root.worldbody.add("body", name=OBSTACLE_BODY, mocap="true", pos=[6.0, -6.0, OBSTACLE_HALF_HEIGHT_M])
    obstacle.add("geom", name=f"{OBSTACLE_BODY}_geom", type="cylinder", size=[0.15, OBSTACLE_HALF_HEIGHT_M], rgba=[0.9, 0.5, 0.1, 1])
    mark = root.worldbody.add("body", name=TARGET_MARK_BODY, mocap="true", pos=list(TARGET_MARK_PARKED_POS_M))
    mark.add(
        "geom", name=f"{TARGET_MARK_BODY}_geom", type="cylinder", size=[TARGET_MARK_RADIUS_M, TARGET_MARK_HALF_THICKNESS_M],
        rgba=list(TARGET_MARK_RGBA), contype=0, conaffinity=0, mass=0.0,
    )
    _add_props(root)
    return root


def _add_props(root: mjcf.RootElement) -> None:
    common = dict(contype=PROP_CONTYPE, conaffinity=PROP_CONAFFINITY, condim=4, friction=PROP_FRICTION)
    bottle = root.worldbody.add("body", name="bottle", pos=[0, 0, -5])
    bottle.add("freejoint", name="bottle_free")
    bottle.add(
        "geom", name="bottle_geom", type="cylinder", size=[BOTTLE_RADIUS_M, BOTTLE_HALF_HEIGHT_M],
        mass=BOTTLE_MASS_KG, rgba=[0.1, 0.5, 0.9, 1], **common,
    )
    bottle.add("geom", name="bottle_cap", type="cylinder", size=[0.012, 0.012], pos=[0, 0, BOTTLE_HALF_HEIGHT_M + 0.012], mass=0.01, rgba=[0.9, 0.9, 0.9, 1], **common)

    rod = root.worldbody.add("body", name="rod", pos=[0, 0, -5])
    rod.add("freejoint", name="rod_free")
    rod.add(
        "geom", name="rod_geom", type="capsule", size=[ROD_RADIUS_M, ROD_HALF_LENGTH_M], euler=[0, 1.5707963267948966, 0],
        mass=ROD_MASS_KG, rgba=[0.85, 0.55, 0.1, 1], **common,
    )

    box = root.worldbody.add("body", name="container", pos=[0, 0, -5])
    box.add("freejoint", name="container_free")
    a, h, t = CONTAINER_HALF_INNER_M, CONTAINER_HALF_HEIGHT_M, CONTAINER_WALL_M
    wall_mass = CONTAINER_MASS_KG / 5
    rgba = [0.8, 0.2, 0.25, 1]
    box.add("geom", name="container_bottom", type="box", pos=[0, 0, -h + t / 2], size=[a + t, a + t, t / 2], mass=wall_mass, rgba=rgba, **common)
    for i, (px, py, sx, sy) in enumerate(((a + t / 2, 0, t / 2, a + t), (-a - t / 2, 0, t / 2, a + t), (0, a + t / 2, a, t / 2), (0, -a - t / 2, a, t / 2))):
        box.add("geom", name=f"container_wall{i}", type="box", pos=[px, py, 0], size=[sx, sy, h], mass=wall_mass, rgba=rgba, **common)
    off = CONTAINER_HANDLE_OFFSET_M
    box.add(
        "geom", name="container_handle", type="cylinder", pos=[-off, 0, 0.01],
        size=[CONTAINER_HANDLE_RADIUS_M, CONTAINER_HANDLE_HALF_HEIGHT_M], mass=0.03, rgba=[0.3, 0.3, 0.3, 1],
        solref=CONTAINER_HANDLE_SOLREF, solimp=CONTAINER_HANDLE_SOLIMP, solmix=CONTAINER_HANDLE_SOLMIX, **common,
    )
    for k, dz in enumerate((0.035, -0.015)):
        box.add(
            "geom", name=f"container_handle_arm{k}", type="box", pos=[-(a + t + off) / 2, 0, 0.01 + dz],
            size=[(off - a - t) / 2, 0.006, 0.006], mass=0.005, rgba=[0.3, 0.3, 0.3, 1], **common,
        )
