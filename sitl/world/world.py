"""The simulated world: a layout's MuJoCo scene, the kinematic multirotor in it, collisions and
the drone's forward camera.

Why the drone is a free-joint body whose qpos we set (and not a mocap body or a MuJoCo-simulated
rigid body): the kinematic model (``sitl.dynamics``) owns the motion; MuJoCo only answers "does
the hull touch anything" and "what does the camera see". MuJoCo skips contacts between two static
bodies, and a mocap body counts as static, so a mocap hull would never touch the static scene; a
free-joint body does. Physics integration is never run (no ``mj_step``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from dataclasses import dataclass, replace
from types import TracebackType

import numpy as np

from sitl.dynamics import Multirotor, MultirotorLimits, MultirotorState
from sitl.world.layout import Layout, generate_layout
from sitl.world.scene import (
    CameraConfig,
    build_mjcf,
    fpv_geomgroup,
    ned_to_mj,
    top_geomgroup,
    yaw_quat_mj,
)


def _egl_works() -> bool:
    """Whether an EGL device display initialises (Mesa's llvmpipe counts), the way MuJoCo's EGL
    backend opens one (EGL_EXT_device_enumeration), without importing mujoco or PyOpenGL."""
    try:
        egl = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
    except OSError:
        return False
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    query_addr = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    display_addr = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not query_addr or not display_addr:
        return False
    query = ctypes.CFUNCTYPE(
        ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_int)
    )(query_addr)
    get_display = ctypes.CFUNCTYPE(
        ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p
    )(display_addr)
    devices = (ctypes.c_void_p * 8)()
    count = ctypes.c_int(0)
    if not query(8, devices, ctypes.byref(count)):
        return False
    egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    egl.eglTerminate.argtypes = [ctypes.c_void_p]
    for device in devices[: count.value]:
        display = get_display(0x313F, device, None)  # EGL_PLATFORM_DEVICE_EXT
        if display and egl.eglInitialize(display, None, None):
            egl.eglTerminate(display)
            return True
    return False


def configure_offscreen_gl() -> str:
    """Choose MuJoCo's offscreen GL backend before mujoco is imported: EGL, else OSMesa when
    it is installed (with neither, EGL stays and the error surfaces when a renderer is made).

    MuJoCo reads MUJOCO_GL once, when it is first imported; a value the user set is kept.
    """
    if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules:
        use_osmesa = not _egl_works() and ctypes.util.find_library("OSMesa") is not None
        os.environ["MUJOCO_GL"] = "osmesa" if use_osmesa else "egl"
    backend = os.environ.get("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


configure_offscreen_gl()

import mujoco  # noqa: E402  (must follow the backend choice above)

DEFAULT_CAMERA = CameraConfig(width=160, height=120, fov_deg=82.6)


def _gl_context_module():
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # older MuJoCo layouts
        from mujoco import gl_context  # type: ignore[no-redef]
    return gl_context


def _require_offscreen_backend() -> None:
    """Fail with a clear message (not a GL abort) when mujoco was imported before
    ``configure_offscreen_gl`` ran and fell back to GLFW on a machine without a display."""
    module = getattr(getattr(_gl_context_module(), "GLContext", None), "__module__", "")
    if module.endswith(("egl", "osmesa")) or os.environ.get("DISPLAY"):
        return
    raise RuntimeError(
        "mujoco was imported before sitl.world chose an offscreen GL backend and has no display;"
        " import sitl.world before mujoco, or set MUJOCO_GL=egl (or osmesa)"
    )


class FrameRenderer:
    """Offscreen RGB rendering that keeps one GL context across models.

    Why not ``mujoco.Renderer``: it makes a new GL context per model, and the first MjrContext
    in a fresh GL context costs ~0.12 s on llvmpipe (later ones ~8 ms), which would dominate a
    lockstep episode since every reset with a new layout builds a new model. This is the same
    mjv_updateScene / mjr_render / mjr_readPixels sequence ``mujoco.Renderer`` runs.
    """

    def __init__(self, max_width: int, max_height: int) -> None:
        _require_offscreen_backend()
        self._gl = _gl_context_module().GLContext(max_width, max_height)
        self._gl.make_current()
        self._model: mujoco.MjModel | None = None
        self._context: mujoco.MjrContext | None = None
        self._scene: mujoco.MjvScene | None = None
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED

    def bind(self, model: mujoco.MjModel) -> None:
        """Upload a (new) model's textures; call after every model rebuild."""
        self._gl.make_current()
        if self._context is not None:
            self._context.free()
        # smallest font: no text is drawn, and the font texture is built per context
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 4 * model.ngeom))
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            self._scene.flags[flag] = 0
        self._model = model

    def render(
        self, data: mujoco.MjData, camera_id: int, option: mujoco.MjvOption, width: int, height: int
    ) -> np.ndarray:
        if self._model is None or self._context is None or self._scene is None:
            raise RuntimeError("FrameRenderer.bind(model) first (or it was closed)")
        self._gl.make_current()
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            self._model, data, option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        rect = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(rect, self._scene, self._context)
        pixels = np.empty((height, width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(pixels, None, rect, self._context)
        return np.ascontiguousarray(pixels[::-1])  # OpenGL rows run bottom-up

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None
        self._model = None


@dataclass(frozen=True)
class StepResult:
    collided: bool  # the hull touched something during this step
    new_collision: bool  # a contact started during this step (counted once per event)
    collisions: int  # collision events since the last reset
    time_s: float  # simulated time after the step


class World:
    """One scenario instance with a vehicle in it, advanced in lockstep by ``step``."""

    def __init__(
        self,
        scenario: str,
        seed: int,
        camera: CameraConfig | None = DEFAULT_CAMERA,
        limits: MultirotorLimits | None = None,
        physics_dt_s: float = 0.005,
        layout: Layout | None = None,
    ) -> None:
        if physics_dt_s <= 0:
            raise ValueError("physics_dt_s must be positive")
        self.scenario = scenario
        self.camera = camera
        self.physics_dt_s = physics_dt_s
        self.vehicle = Multirotor(limits)
        self._renderer: FrameRenderer | None = None  # made on first render, kept across layouts
        self._bound = False  # whether the renderer holds the current model
        self._fpv_option = mujoco.MjvOption()
        self._fpv_option.geomgroup[:] = fpv_geomgroup()
        self._load(layout if layout is not None else generate_layout(scenario, seed))
        self.reset()

    # --- model ---------------------------------------------------------------------------

    def _load(self, layout: Layout) -> None:
        """Build the MJCF and model for a layout (once per layout); the renderer rebinds lazily."""
        self._bound = False
        self.layout = layout
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(layout, self.camera))
        self.data = mujoco.MjData(self.model)
        joint = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, "drone_free")
        self._qpos_adr = int(self.model.jnt_qposadr[joint])
        self._hull = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "drone_hull")

    def _render(self, camera: str, option: mujoco.MjvOption, width: int, height: int):
        if self._renderer is None:
            size = int(self.model.vis.global_.offwidth)
            self._renderer = FrameRenderer(size, size)
        if not self._bound:
            self._renderer.bind(self.model)
            self._bound = True
        self._pose_to_mujoco(self.vehicle.state)  # also right after a direct vehicle.reset
        mujoco.mj_forward(self.model, self.data)  # camera poses are computed here, not earlier
        camera_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        return self._renderer.render(self.data, camera_id, option, width, height)

    def _pose_to_mujoco(self, state: MultirotorState) -> None:
        adr = self._qpos_adr
        self.data.qpos[adr : adr + 3] = ned_to_mj(*state.position_ned)
        self.data.qpos[adr + 3 : adr + 7] = yaw_quat_mj(state.yaw_rad)

    def _hull_clearance_m(self) -> float:
        """Smallest hull-to-scene distance MuJoCo's collision pipeline reports at the current
        pose (negative: penetrating); inf when nothing is within the hull's contact margin."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_collision(self.model, self.data)
        n = self.data.ncon
        if n == 0:
            return float("inf")
        contacts = self.data.contact
        mine = (contacts.geom[:n] == self._hull).any(axis=1)
        return float(contacts.dist[:n][mine].min()) if mine.any() else float("inf")

    # --- public API ----------------------------------------------------------------------

    @property
    def state(self) -> MultirotorState:
        return self.vehicle.state

    @property
    def collisions(self) -> int:
        return self._collisions

    def reset(
        self, seed: int | None = None, start_altitude_m: float = 0.0, layout: Layout | None = None
    ) -> MultirotorState:
        """Back to the start pose (a new layout when ``seed`` differs from the current one, or
        ``layout`` itself: a multi-goal layout, or one flown to another of its goals);
        ``start_altitude_m`` > 0 starts the vehicle hovering above the start."""
        if layout is not None:
            if layout != self.layout:
                self._load(layout)
        elif seed is not None and int(seed) != self.layout.seed:
            self._load(generate_layout(self.scenario, int(seed)))
        lay = self.layout
        self.vehicle.reset(
            (lay.start_north_m, lay.start_east_m, -start_altitude_m), lay.start_yaw_rad
        )
        self._collisions = 0
        self._touching = False
        self._pose_to_mujoco(self.vehicle.state)
        mujoco.mj_forward(self.model, self.data)
        return self.vehicle.state

    def place(self, position_ned: tuple[float, float, float], yaw_rad: float) -> MultirotorState:
        """Put the vehicle at a pose, at rest (for recording views and routes; no collision
        check: the caller picks a free pose)."""
        self.vehicle.reset(position_ned, yaw_rad)
        self._touching = False
        self._pose_to_mujoco(self.vehicle.state)
        mujoco.mj_forward(self.model, self.data)
        return self.vehicle.state

    def set_velocity_target_ned(
        self, north_m_s: float, east_m_s: float, down_m_s: float, yaw_rate_rad_s: float
    ) -> None:
        self.vehicle.set_velocity_target_ned(north_m_s, east_m_s, down_m_s, yaw_rate_rad_s)

    def set_velocity_target_body(
        self, forward_m_s: float, right_m_s: float, down_m_s: float, yaw_rate_rad_s: float
    ) -> None:
        self.vehicle.set_velocity_target_body(forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s)

    def step(self, dt_s: float) -> StepResult:
        """Advance dt_s seconds in substeps of at most physics_dt_s.

        A substep that would put the hull into contact is undone: the vehicle goes back to its
        last free pose with zero velocity (it never passes through). One event is counted per
        contact that starts; it ends once the hull is clear by more than its contact margin
        (``scene.HULL_MARGIN_M``), so pushing on against the same obstacle is one event.
        """
        n = max(1, round(dt_s / self.physics_dt_s))
        h = dt_s / n
        collided = new = False
        for _ in range(n):
            before = self.vehicle.state
            after = self.vehicle.step(h)
            self._pose_to_mujoco(after)
            clearance = self._hull_clearance_m()
            if clearance < 0.0:
                collided = True
                if not self._touching:
                    self._touching = True
                    self._collisions += 1
                    new = True
                self.vehicle.state = replace(
                    before,
                    time_s=after.time_s,
                    position_ned=before.position_ned.copy(),
                    velocity_ned=np.zeros(3),
                    yaw_rate_rad_s=0.0,
                )
                self._pose_to_mujoco(self.vehicle.state)
            elif clearance == float("inf"):  # clear by more than the margin: the event is over
                self._touching = False
        return StepResult(collided, new, self._collisions, self.vehicle.state.time_s)

    def follow_pose(
        self,
        position_ned: tuple[float, float, float],
        yaw_rad: float,
        time_s: float,
        velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> StepResult:
        """Put the vehicle where an external autopilot says it is, and check it for contact.

        For pose following (`sitl.pose_follow`): the autopilot's own physics moved the vehicle,
        so nothing is undone here; a contact is counted once per event, as in `step`, and the
        vehicle may well fly on through the obstacle (the autopilot cannot know it is there).
        """
        self.vehicle.state = MultirotorState(
            time_s=float(time_s),
            position_ned=np.array(position_ned, dtype=float),
            velocity_ned=np.array(velocity_ned, dtype=float),
            yaw_rad=float(yaw_rad),
            on_ground=position_ned[2] >= 0.0,
        )
        self._pose_to_mujoco(self.vehicle.state)
        clearance = self._hull_clearance_m()
        collided = new = False
        if clearance < 0.0:
            collided = True
            if not self._touching:
                self._touching = True
                self._collisions += 1
                new = True
        elif clearance == float("inf"):
            self._touching = False
        return StepResult(collided, new, self._collisions, float(time_s))

    def render(self) -> np.ndarray:
        """The drone's forward camera image, (height, width, 3) uint8."""
        if self.camera is None:
            raise RuntimeError("this World was made with camera=None")
        return self._render("fpv", self._fpv_option, self.camera.width, self.camera.height)

    def top_down_image(self, width: int = 480, height: int = 480) -> np.ndarray:
        """A view of the whole room from above (north up, east right), drone shown in red.

        Limited to the model's offscreen buffer (at least 640x640).
        """
        size = int(self.model.vis.global_.offwidth)
        option = mujoco.MjvOption()
        option.geomgroup[:] = top_geomgroup()
        return self._render("top", option, min(width, size), min(height, size))

    def close(self) -> None:
        """Release the GL context now (never left to garbage collection)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
            self._bound = False

    def __enter__(self) -> World:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
