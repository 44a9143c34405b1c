"""Image preparation shared by the model backends (in-process and HTTP).

Both backends get RGB uint8 arrays from the planner and must hand the model at most
`max_pixels` pixels (Qwen2.5-VL's own processor limit is 28*28*1280 = 1003520; a 1920x1200
camera frame is more than twice that). Resizing keeps the aspect ratio, so the colour-labelled
overlay keeps its geometry.
"""

from __future__ import annotations

import base64
import math

import cv2
import numpy as np
from PIL import Image

from offemma_planner.backends.base import BackendError
from offemma_planner.backends.png import encode_png

DEFAULT_MAX_PIXELS = 1003520
IMAGE_FORMATS = ('png', 'jpeg')


def fitted(image: np.ndarray, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """An HxWx3 uint8 RGB array scaled down (area averaging, aspect kept) to at most
    max_pixels pixels; the array itself when it fits.

    Raises BackendError for anything else (wrong dtype, shape or an empty image), so that a bad
    frame is reported by the planner as a backend failure rather than crashing a model call.
    OpenCV's area resize is the filter for shrinking, and several times cheaper than PIL's
    bicubic one (about 100 ms for a 1920x1200 frame on a 2-core machine).
    """
    if not isinstance(image, np.ndarray):
        raise BackendError(f'image must be a numpy array, got {type(image).__name__}')
    if image.dtype != np.uint8:
        raise BackendError(f'image must be uint8 RGB, got dtype {image.dtype}')
    if image.ndim != 3 or image.shape[2] != 3:
        raise BackendError(f'image must be HxWx3 RGB, got shape {image.shape}')
    height, width = image.shape[:2]
    if height == 0 or width == 0:
        raise BackendError(f'image is empty (shape {image.shape})')
    if max_pixels <= 0:
        raise BackendError(f'max_pixels must be positive, got {max_pixels}')
    new_size = fitted_size(width, height, max_pixels)
    if new_size == (width, height):
        return np.ascontiguousarray(image)
    return cv2.resize(image, new_size, interpolation=cv2.INTER_AREA)


def to_pil(image: np.ndarray, max_pixels: int = DEFAULT_MAX_PIXELS) -> Image.Image:
    """An RGB PIL image of at most max_pixels pixels from an HxWx3 uint8 array (see fitted)."""
    return Image.fromarray(fitted(image, max_pixels))


def fitted_size(width: int, height: int, max_pixels: int) -> tuple[int, int]:
    """(width, height) scaled down, aspect kept, so that width * height <= max_pixels."""
    if width * height <= max_pixels:
        return width, height
    scale = math.sqrt(max_pixels / (width * height))
    new_width = max(1, math.floor(width * scale))
    new_height = max(1, math.floor(height * scale))
    # floor() already keeps the product under the limit; the loop guards rounding at the edge.
    while new_width * new_height > max_pixels:
        if new_width >= new_height:
            new_width -= 1
        else:
            new_height -= 1
    return new_width, new_height


def to_data_url(
    image: np.ndarray, max_pixels: int = DEFAULT_MAX_PIXELS, image_format: str = 'png'
) -> str:
    """A base64 data URL (PNG, lossless, by default; JPEG on request) for the chat API.

    PNG is the default because the visual prompt's label colours must reach the model exactly.
    """
    fmt = image_format.lower()
    if fmt == 'jpg':
        fmt = 'jpeg'
    if fmt not in IMAGE_FORMATS:
        raise BackendError(f'image_format must be one of {IMAGE_FORMATS}, got {image_format!r}')
    pixels = fitted(image, max_pixels)
    if fmt == 'png':
        data = encode_png(pixels)  # lossless, about 3x cheaper than OpenCV's encoder
    else:
        ok, jpeg = cv2.imencode('.jpg', cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, 95])
        if not ok:
            raise BackendError(f'could not encode a {image.shape} image as {fmt}')
        data = jpeg.tobytes()
    encoded = base64.b64encode(data).decode('ascii')
    return f'data:image/{fmt};base64,{encoded}'
