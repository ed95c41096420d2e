"""The drone's forward camera: size, content, colours, and that it looks where the drone points."""

import math
import os

import numpy as np
import pytest

from sitl.world import SCENARIOS, CameraConfig, World, configure_offscreen_gl
from sitl.world.scene import fpv_geomgroup
from sitl.world.world import mujoco  # imported after the offscreen GL backend was chosen

pytestmark = pytest.mark.render


def _face_panel(world: World, distance_m: float, turn_rad: float = 0.0) -> None:
    panel = world.layout.goal_panel
    facing = panel.yaw_rad + math.pi
    north = panel.north_m - distance_m * math.cos(facing)
    east = panel.east_m - distance_m * math.sin(facing)
    world.vehicle.reset((north, east, -1.2), facing + turn_rad)


def _panel_fraction(world: World) -> float:
    """Share of fpv pixels showing the goal panel, from MuJoCo's segmentation rendering."""
    cam = world.camera
    mujoco.mj_forward(world.model, world.data)
    world.render()  # syncs the MuJoCo pose with the vehicle state
    goal_body = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, "goal")
    option = mujoco.MjvOption()
    option.geomgroup[:] = fpv_geomgroup()
    with mujoco.Renderer(world.model, cam.height, cam.width) as seg:
        seg.enable_segmentation_rendering()
        seg.update_scene(world.data, "fpv", option)
        ids = seg.render()[..., 0]
    panel_geoms = np.flatnonzero(world.model.geom_bodyid == goal_body)
    return float(np.isin(ids, panel_geoms).mean())


def test_backend_is_chosen_before_mujoco():
    assert configure_offscreen_gl() in ("egl", "osmesa")
    assert os.environ["PYOPENGL_PLATFORM"] == os.environ["MUJOCO_GL"]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_render_size_dtype_and_varied_colours(scenario):
    with World(scenario, 3) as world:
        world.reset(start_altitude_m=1.2)
        image = world.render()
        assert image.shape == (120, 160, 3) and image.dtype == np.uint8
        assert image.std() > 15
        colours = np.unique((image // 16).reshape(-1, 3), axis=0)
        assert len(colours) > 40  # textures and many materials, not a few flat colours
        assert np.ptp(image.reshape(-1, 3).mean(axis=0)) >= 0 and image.max() > 100  # lit


def test_configured_size_and_fov():
    cam = CameraConfig(width=85, height=64, fov_deg=90.0)
    assert cam.fovy_deg == pytest.approx(2 * math.degrees(math.atan(64 / 85)))
    with World("box", 1, camera=cam) as world:
        world.reset(start_altitude_m=1.2)
        assert world.render().shape == (64, 85, 3)
        fovy = world.model.cam_fovy[
            mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_CAMERA, "fpv")
        ]
        assert fovy == pytest.approx(cam.fovy_deg, rel=1e-3)


def test_camera_looks_forward_along_the_drone_yaw():
    with World("box", 6) as world:
        _face_panel(world, 3.0)
        far = _panel_fraction(world)
        far_image = world.render().astype(float)
        _face_panel(world, 1.2)
        near = _panel_fraction(world)
        _face_panel(world, 1.2, turn_rad=math.pi)
        away = _panel_fraction(world)
        away_image = world.render().astype(float)
        assert near > far * 2 > 0.02
        assert away == 0.0
        assert np.abs(far_image - away_image).mean() > 10


def test_goal_photo_shows_on_the_panel():
    with World("furniture", 2) as world:
        _face_panel(world, 1.0)
        image = world.render()
        centre = image[40:80, 60:100].reshape(-1, 3).astype(float)
        assert centre.std(axis=0).mean() > 10  # a photo, not a flat board


def test_render_matches_after_reset_and_is_deterministic():
    with World("barrier", 9) as world:
        world.reset(start_altitude_m=1.2)
        a = world.render()
        world.reset(10, start_altitude_m=1.2)
        b = world.render()
        world.reset(9, start_altitude_m=1.2)
        c = world.render()
        assert np.array_equal(a, c)
        assert not np.array_equal(a, b)


def test_top_down_image():
    with World("barrier", 1, camera=None) as world:
        image = world.top_down_image(200, 200)
        assert image.shape == (200, 200, 3) and image.std() > 10
