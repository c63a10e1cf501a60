"""The pictures the renderer warps: ``skimage.data`` images, grey, resized and
lightly blurred (scikit-image is an optional dependency, imported on use)."""

from __future__ import annotations

import numpy as np

from .._errors import CamobsInputError
from ._opencv import INSTALL_HINT, _cv2

# The test video's pictures; the demo (render_demo) uses another one, DEMO_IMAGE.
MOSAIC = ("astronaut", "coffee", "camera", "rocket")
DEMO_IMAGE = "chelsea"
DEMO_OBJECT_IMAGE = "gravel"


def _skimage_grey(name: str) -> np.ndarray:
    cv2 = _cv2()
    try:
        import skimage.data
    except ImportError as err:  # pragma: no cover
        raise ImportError(f"the built-in textures need scikit-image: {INSTALL_HINT}") from err
    if not hasattr(skimage.data, name):
        raise CamobsInputError(f"skimage.data has no image named {name!r}")
    img = np.asarray(getattr(skimage.data, name)())
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3].astype(np.uint8), cv2.COLOR_RGB2GRAY)
    return img.astype(np.float32)


def texture(name: str = "mosaic", size: tuple[int, int] = (1024, 768), *, blur: float = 0.7) -> np.ndarray:
    """A grey float32 texture of ``size`` = (width, height) px: ``skimage.data.<name>``,
    or for ``"mosaic"`` four of its pictures side by side at native resolution
    (more corners than any one of them). It is resized to ``size`` (area or bicubic
    interpolation) and lightly blurred so that the warps do not alias."""
    cv2 = _cv2()
    if name == "mosaic":
        tiles = [_skimage_grey(n) for n in MOSAIC]
        th = 400  # every tile scaled to this height, then two rows of two
        tiles = [cv2.resize(t, (int(round(t.shape[1] * th / t.shape[0])), th), interpolation=cv2.INTER_AREA)
                 for t in tiles]
        rows = [np.concatenate(tiles[:2], axis=1), np.concatenate(tiles[2:], axis=1)]
        width = min(r.shape[1] for r in rows)
        img = np.concatenate([r[:, :width] for r in rows], axis=0)
    else:
        img = _skimage_grey(name)
    size = tuple(int(s) for s in size)
    shrink = size[0] < img.shape[1] and size[1] < img.shape[0]
    img = cv2.resize(img, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    return img
