"""Textures for the scene: real photographs (scikit-image's bundled data) and MuJoCo builtins.

A camera-based planner needs something to see: flat single colours give it nothing to match.
Photos are written once as PNG files into a cache folder (MuJoCo loads textures from files) and
are also what the companion's goal pool can use as goal images (``goal_image_path``).
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import skimage.data
from skimage.transform import resize

#: name -> loader returning an RGB or grey image (photos ship inside scikit-image).
PHOTOS: dict[str, Callable[[], np.ndarray]] = {
    "chelsea": skimage.data.chelsea,
    "coffee": skimage.data.coffee,
    "astronaut": skimage.data.astronaut,
    "rocket": skimage.data.rocket,
    "motorcycle": lambda: skimage.data.stereo_motorcycle()[0],
    "hubble": skimage.data.hubble_deep_field,
    "retina": skimage.data.retina,
    "ihc": skimage.data.immunohistochemistry,
    "colorwheel": skimage.data.colorwheel,
    "cameraman": skimage.data.camera,
    "coins": skimage.data.coins,
    # surface textures (grey; tinted by the material colour)
    "brick": skimage.data.brick,
    "grass": skimage.data.grass,
    "gravel": skimage.data.gravel,
}

_MAX_SIDE_PX = 256  # small textures keep model compile and upload fast; the camera is 160x120


def cache_dir() -> Path:
    """Where PNG textures live: $VLFLY_CACHE_DIR/textures, else ~/.cache/vlfly/textures."""
    root = os.environ.get("VLFLY_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "vlfly"
    )
    path = Path(root) / "textures"
    path.mkdir(parents=True, exist_ok=True)
    return path


@functools.cache
def photo(name: str) -> np.ndarray:
    """The photo as a read-only RGB uint8 array, longest side at most 256 px (cached: layouts
    are rebuilt every episode and resizing costs tens of milliseconds)."""
    image = np.asarray(PHOTOS[name]())
    if image.ndim == 2:
        image = np.stack([image] * 3, axis=-1)
    image = image[..., :3]
    scale = _MAX_SIDE_PX / max(image.shape[:2])
    if scale < 1.0:
        shape = (round(image.shape[0] * scale), round(image.shape[1] * scale))
        image = resize(image, shape, anti_aliasing=True, preserve_range=True)
    image = np.ascontiguousarray(np.clip(image, 0, 255).astype(np.uint8))
    image.flags.writeable = False
    return image


def photo_path(name: str) -> Path:
    """PNG file of the photo in the cache, written atomically on first use (parallel safe)."""
    import cv2  # only needed to write the file once

    path = cache_dir() / f"{name}.png"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
        os.close(fd)
        if not cv2.imwrite(tmp, cv2.cvtColor(photo(name), cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write texture {tmp}")
        os.replace(tmp, path)
    return path


def goal_image_path(goal_image: str) -> Path:
    """The goal photo file for ``Layout.goal_image`` (what the goal panel shows)."""
    return photo_path(goal_image)


def _rgb(c: np.ndarray) -> str:
    return " ".join(f"{v:.3f}" for v in c)


def random_colour(rng: np.random.Generator, lo: float = 0.15, hi: float = 0.9) -> np.ndarray:
    return rng.uniform(lo, hi, 3)


def builtin_texture(rng: np.random.Generator, name: str) -> str:
    """A MuJoCo builtin 2D texture with random colours: checker, gradient or noisy flat."""
    kind = rng.choice(["checker", "gradient", "flat", "checker"])
    c1, c2 = random_colour(rng), random_colour(rng)
    attrs = f'name="{name}" type="2d" builtin="{kind}" rgb1="{_rgb(c1)}" rgb2="{_rgb(c2)}"'
    attrs += ' width="64" height="64"'
    if kind == "flat":
        attrs += f' mark="random" random="{rng.uniform(0.05, 0.3):.2f}" markrgb="{_rgb(c2)}"'
    elif kind == "checker" and rng.random() < 0.5:
        attrs += f' mark="edge" markrgb="{_rgb(random_colour(rng))}"'
    return f"<texture {attrs}/>"


def image_texture(name: str, photo_name: str) -> str:
    return f'<texture name="{name}" type="2d" file="{photo_path(photo_name)}"/>'


def material(name: str, texture: str, texrepeat: tuple[float, float] = (1, 1), rgba=None) -> str:
    """A matte material (no specular highlights or reflections: cheaper and no glare)."""
    rgba_attr = f' rgba="{_rgb(rgba)} 1"' if rgba is not None else ""
    return (
        f'<material name="{name}" texture="{texture}" texrepeat="{texrepeat[0]} {texrepeat[1]}"'
        f' texuniform="true" specular="0" shininess="0" reflectance="0"{rgba_attr}/>'
    )


def photo_material(name: str, texture: str) -> str:
    """A material that stretches one copy of a photo over its face."""
    return (
        f'<material name="{name}" texture="{texture}" texrepeat="1 1" texuniform="false"'
        ' specular="0" shininess="0" reflectance="0" emission="0.3"/>'
    )
