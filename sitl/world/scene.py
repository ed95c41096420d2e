"""Layout -> MJCF: the room, obstacles, goal panel, posters, the drone body and its camera.

Frame mapping (hidden here and in ``world.py``): MuJoCo is z-up, so a world NED point
(north, east, down) sits at MuJoCo (x, y, z) = (north, -east, -down). That is a proper rotation
(180 degrees about north), so a NED yaw (clockwise from north) is a MuJoCo rotation of -yaw about z.

Rendering is tuned for CPU speed: no shadows, no reflections, no multisampling, matte materials,
a headlight plus one directional light so every face is lit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.world import textures
from sitl.world.layout import Layout, Obstacle

DRONE_RADIUS_M = 0.15
HULL_MARGIN_M = 0.03  # contacts are reported this far out: a collision event ends beyond it
WALL_THICKNESS_M = 0.1

# Geom groups: what each camera shows (see ``fpv_geomgroup``/``top_geomgroup``).
GROUP_STATIC, GROUP_CEILING, GROUP_DRONE = 0, 1, 3


@dataclass(frozen=True)
class CameraConfig:
    """The drone's forward camera. ``fov_deg`` is horizontal (82.6: the paper's Tello)."""

    width: int = 160
    height: int = 120
    fov_deg: float = 82.6

    @property
    def fovy_deg(self) -> float:
        """MuJoCo's ``fovy`` is vertical: convert through the image aspect ratio."""
        half = math.radians(self.fov_deg) / 2.0
        return math.degrees(2.0 * math.atan(math.tan(half) * self.height / self.width))


def ned_to_mj(north: float, east: float, down: float) -> tuple[float, float, float]:
    return (north, -east, -down)


def yaw_quat_mj(yaw_rad: float) -> tuple[float, float, float, float]:
    """MuJoCo quaternion (w, x, y, z) for a NED yaw."""
    return (math.cos(-yaw_rad / 2.0), 0.0, 0.0, math.sin(-yaw_rad / 2.0))


def _f(*values: float) -> str:
    return " ".join(f"{v:.4f}" for v in values)


def _obstacle_body(ob: Obstacle, material: str) -> str:
    """A static body at the obstacle's pose; each part (or the solid footprint) is a box geom."""
    parts = ob.parts or ()
    geoms = []
    if not parts:
        geoms.append((0.0, 0.0, ob.height_m / 2, ob.half_x_m, ob.half_y_m, ob.height_m / 2))
    for p in parts:
        geoms.append(
            (p.x_m, -p.y_m, p.bottom_m + p.height_m / 2, p.half_x_m, p.half_y_m, p.height_m / 2)
        )
    x, y, _ = ned_to_mj(ob.north_m, ob.east_m, 0.0)
    lines = [f'<body name="{ob.name}" pos="{_f(x, y, 0)}" quat="{_f(*yaw_quat_mj(ob.yaw_rad))}">']
    for k, (gx, gy, gz, hx, hy, hz) in enumerate(geoms):
        lines.append(
            f'  <geom name="{ob.name}_{k}" type="box" pos="{_f(gx, gy, gz)}"'
            f' size="{_f(hx, hy, hz)}" material="{material}"/>'
        )
    lines.append("</body>")
    return "\n".join(lines)


def _photo_plane(name: str, material: str, pos, xyaxes, half_w: float, half_h: float) -> str:
    """A visual-only plane showing one photo (planes are infinite for collisions: never collide)."""
    return (
        f'<geom name="{name}" type="plane" pos="{_f(*pos)}" xyaxes="{_f(*xyaxes)}"'
        f' size="{_f(half_w, half_h, 0.1)}" material="{material}" contype="0" conaffinity="0"/>'
    )


def _aspect(photo_name: str) -> float:
    h, w = textures.photo(photo_name).shape[:2]
    return h / w


def build_mjcf(layout: Layout, camera: CameraConfig | None = None) -> str:
    """The MJCF XML string of the layout's world, with the drone at its start pose."""
    camera = camera or CameraConfig()
    rng = np.random.default_rng(np.random.SeedSequence([layout.seed, 7919, layout.attempt]))
    hn, he, wall_h = layout.room_half_north_m, layout.room_half_east_m, layout.wall_height_m
    assets: list[str] = []
    body: list[str] = []

    # Floor and walls: photographed surfaces tinted by a random colour.
    floor_photo = str(rng.choice(["gravel", "grass"]))
    assets.append(textures.image_texture("tex_floor", floor_photo))
    assets.append(textures.material("mat_floor", "tex_floor", (0.5, 0.5), rng.uniform(0.5, 1.0, 3)))
    assets.append(textures.image_texture("tex_wall", "brick"))
    assets.append(textures.material("mat_wall", "tex_wall", (0.7, 0.7), rng.uniform(0.5, 1.0, 3)))
    assets.append(textures.builtin_texture(rng, "tex_ceiling"))
    assets.append(textures.material("mat_ceiling", "tex_ceiling", (0.5, 0.5)))
    body.append(
        f'<geom name="floor" type="plane" size="{_f(hn, he, 0.1)}" material="mat_floor"'
        ' contype="0" conaffinity="0"/>'
    )
    t = WALL_THICKNESS_M / 2
    for name, pos, size in (
        ("wall_n", (hn + t, 0, wall_h / 2), (t, he + 2 * t, wall_h / 2)),
        ("wall_s", (-hn - t, 0, wall_h / 2), (t, he + 2 * t, wall_h / 2)),
        ("wall_e", (0, -he - t, wall_h / 2), (hn, t, wall_h / 2)),
        ("wall_w", (0, he + t, wall_h / 2), (hn, t, wall_h / 2)),
    ):
        body.append(
            f'<geom name="{name}" type="box" pos="{_f(*pos)}" size="{_f(*size)}"'
            ' material="mat_wall"/>'
        )
    body.append(
        f'<geom name="ceiling" type="box" pos="{_f(0, 0, wall_h + t)}" size="{_f(hn, he, t)}"'
        f' material="mat_ceiling" group="{GROUP_CEILING}" contype="0" conaffinity="0"/>'
    )

    # Obstacles: each its own random builtin texture.
    for ob in layout.obstacles:
        assets.append(textures.builtin_texture(rng, f"tex_{ob.name}"))
        repeat = float(rng.uniform(1.0, 4.0))
        assets.append(textures.material(f"mat_{ob.name}", f"tex_{ob.name}", (repeat, repeat)))
        body.append(_obstacle_body(ob, f"mat_{ob.name}"))

    # Goal panel: a board (collides) with the goal photo on its face towards the start.
    assets.append(textures.builtin_texture(rng, "tex_panel"))
    assets.append(textures.material("mat_panel", "tex_panel", (2, 2)))
    assets.append(textures.image_texture("tex_goal", layout.goal_image))
    assets.append(textures.photo_material("mat_goal", "tex_goal"))
    body.append(_goal_body("goal", layout.goal_panel, "mat_goal", layout.goal_image))

    # Posters on the walls, facing into the room.
    for k, (photo_name, wall, offset) in enumerate(layout.posters):
        tex = f"tex_poster_{k}"
        assets.append(textures.image_texture(tex, photo_name))
        assets.append(textures.photo_material(f"mat_poster_{k}", tex))
        half_w = float(rng.uniform(0.4, 0.7))
        half_h = half_w * _aspect(photo_name)
        z = float(rng.uniform(1.1, 1.6))
        # (position, x axis (image right seen from inside), y axis up); normal = x cross y
        pos, xyaxes = {
            "n": ((hn - 0.01, -offset, z), (0, 1, 0, 0, 0, 1)),
            "s": ((-hn + 0.01, -offset, z), (0, -1, 0, 0, 0, 1)),
            "e": ((offset, -he + 0.01, z), (1, 0, 0, 0, 0, 1)),
            "w": ((offset, he - 0.01, z), (-1, 0, 0, 0, 0, 1)),
        }[wall]
        body.append(_photo_plane(f"poster_{k}", f"mat_poster_{k}", pos, xyaxes, half_w, half_h))

    # The other candidate goals of a multi-goal layout (after the posters: a single-goal
    # layout's scene, random textures included, is what it always was).
    for k, goal in enumerate(layout.other_goals, start=1):
        assets.append(textures.image_texture(f"tex_goal_{k}", goal.image))
        assets.append(textures.photo_material(f"mat_goal_{k}", f"tex_goal_{k}"))
        body.append(_goal_body(f"goal_{k}", goal.panel, f"mat_goal_{k}", goal.image))

    # The drone: a free body whose pose the kinematic model sets; its hull is hidden from its
    # own camera (geom group) and is the only geom that collides with the scene. The body
    # origin is the vehicle's reported position, at its feet (on the floor when landed): the
    # hull and the camera sit one hull radius above it, so a landed camera sees the room.
    sx, sy, sz = ned_to_mj(*layout.start_ned)
    top_h = 1.15 * max(hn, he) / math.tan(math.radians(30))
    size = max(camera.width, camera.height, 640)
    xml = f"""<mujoco model="vlfly_{layout.scenario}_{layout.seed}">
  <compiler angle="radian"/>
  <option timestep="0.005" gravity="0 0 0"/>
  <statistic extent="{max(hn, he) * 2:.3f}" center="0 0 1"/>
  <visual>
    <global offwidth="{size}" offheight="{size}"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <map znear="0.005" zfar="10"/>
  </visual>
  <asset>
    {chr(10).join("    " + a for a in assets).strip()}
  </asset>
  <worldbody>
    <light name="sun" directional="true" castshadow="false" pos="0 0 5" dir="0.3 0.2 -1"
           diffuse="0.4 0.4 0.4" specular="0 0 0"/>
    <camera name="top" pos="0 0 {top_h:.3f}" xyaxes="0 -1 0 1 0 0" fovy="60"/>
    {chr(10).join("    " + b for b in body).strip()}
    <body name="drone" pos="{_f(sx, sy, sz)}" quat="{_f(*yaw_quat_mj(layout.start_yaw_rad))}">
      <freejoint name="drone_free"/>
      <geom name="drone_hull" type="sphere" size="{DRONE_RADIUS_M}" rgba="0.9 0.1 0.1 1"
            pos="0 0 {DRONE_RADIUS_M}" group="{GROUP_DRONE}" contype="1" conaffinity="1"
            margin="{HULL_MARGIN_M}"/>
      <camera name="fpv" pos="0.05 0 {DRONE_RADIUS_M}" xyaxes="0 -1 0 0 0 1"
              fovy="{camera.fovy_deg:.4f}"/>
    </body>
  </worldbody>
</mujoco>
"""
    return xml


def _goal_body(name: str, panel: Obstacle, material: str, image: str) -> str:
    """A goal panel: a board (collides) with its photo on the face towards the start."""
    half_w = panel.half_y_m * 0.95
    half_h = min(half_w * _aspect(image), 0.7)
    px, py, _ = ned_to_mj(panel.north_m, panel.east_m, 0.0)
    return (
        f'<body name="{name}" pos="{_f(px, py, 0)}" quat="{_f(*yaw_quat_mj(panel.yaw_rad))}">'
        f'\n  <geom name="{name}_board" type="box" pos="{_f(0, 0, panel.height_m / 2)}"'
        f' size="{_f(panel.half_x_m, panel.half_y_m, panel.height_m / 2)}" material="mat_panel"/>'
        f"\n  "
        + _photo_plane(
            f"{name}_photo",
            material,
            (panel.half_x_m + 0.005, 0, 1.25),
            (0, 1, 0, 0, 0, 1),
            half_w,
            half_h,
        )
        + "\n</body>"
    )


def fpv_geomgroup() -> tuple[int, ...]:
    """Groups the drone's own camera shows: everything but its hull."""
    return (1, 1, 1, 0, 0, 0)


def top_geomgroup() -> tuple[int, ...]:
    """Groups the top-down view shows: everything but the ceiling (it would hide the room)."""
    return (1, 0, 1, 1, 0, 0)
