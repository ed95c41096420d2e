"""Regenerate the bundled goal pool (`models/data/goal_pool/`) from installed packages.

The ten item photographs ship inside scikit-image and matplotlib, so the pool is rebuilt from
them rather than trusted as opaque binaries: every photo is converted to RGB, shrunk to at most
320 px on its long side (Lanczos) and written as JPEG quality 85 without EXIF or timestamps, so
the output is byte-identical from run to run with the same Pillow version.

Run: `.venv/bin/python models/data/make_pool.py [--out DIR]`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image

POOL_DIR = Path(__file__).resolve().parent / "goal_pool"
MAX_SIDE_PX = 320
JPEG_QUALITY = 85


def _skimage(name: str) -> Callable[[], np.ndarray]:
    def load() -> np.ndarray:
        import skimage.data

        return np.asarray(getattr(skimage.data, name)())

    return load


def _motorcycle() -> np.ndarray:
    import skimage.data

    return np.asarray(skimage.data.stereo_motorcycle()[0])


def _gift_box() -> np.ndarray:
    import matplotlib.cbook

    path = matplotlib.cbook.get_sample_data("Minduka_Present_Blue_Pack.png", asfileobj=False)
    with Image.open(path) as image:
        rgba = image.convert("RGBA")
    # The PNG is transparent around the present: composite it on white like a product photo.
    canvas = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
    return np.asarray(Image.alpha_composite(canvas, rgba).convert("RGB"))


# item name -> loader; the order and names follow the grounding brief's item table.
ITEM_SOURCES: dict[str, Callable[[], np.ndarray]] = {
    "cat": _skimage("chelsea"),
    "coffee cup": _skimage("coffee"),
    "rocket": _skimage("rocket"),
    "astronaut": _skimage("astronaut"),
    "motorcycle": _motorcycle,
    "camera": _skimage("camera"),
    "coins": _skimage("coins"),
    "blue gift box": _gift_box,
    "horse": _skimage("horse"),
    "moon": _skimage("moon"),
}


def to_rgb_uint8(array: np.ndarray) -> np.ndarray:
    """Grey, binary or RGBA arrays -> (H, W, 3) uint8 RGB."""
    if array.dtype == bool:
        array = array.astype(np.uint8) * 255  # skimage's horse: True = white background
    array = np.asarray(array)
    if array.dtype != np.uint8:
        array = np.clip(array, 0, 255).astype(np.uint8)
    if array.ndim == 2:
        array = np.stack([array] * 3, axis=-1)
    return np.ascontiguousarray(array[..., :3])


def file_name(item: str) -> str:
    return item.replace(" ", "_") + ".jpg"


def write_pool(out_dir: Path = POOL_DIR) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for item, load in ITEM_SOURCES.items():
        image = Image.fromarray(to_rgb_uint8(load()))
        image.thumbnail((MAX_SIDE_PX, MAX_SIDE_PX), Image.Resampling.LANCZOS)
        path = out_dir / file_name(item)
        image.save(path, format="JPEG", quality=JPEG_QUALITY, optimize=True)
        written.append(path)
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=POOL_DIR)
    args = parser.parse_args()
    for path in write_pool(args.out):
        print(f"{path}  {path.stat().st_size / 1024:.1f} KiB")


if __name__ == "__main__":
    main()
