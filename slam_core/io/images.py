"""PNG images through OpenCV, in RGB order (OpenCV's BGR stays inside this module)."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from slam_core.errors import FormatError
from slam_core.io.quiet import quiet_native_output


def read_concurrently(*reads):
    """Call the no-argument callables ``reads`` (a frame's image decoders: OpenCV's release the GIL) on two
    threads, this one and one helper, and return their results in order; where some fail, the first failure
    in argument order is raised (the one reading them one after another would raise). A thread per call, no
    pool: nothing is left behind to break a process forked later. One read runs here, without a thread."""
    if len(reads) < 2:
        return [r() for r in reads]
    out, errors = [None] * len(reads), [None] * len(reads)

    def run(which):
        for k in which:
            try:
                out[k] = reads[k]()
            except BaseException as e:  # noqa: BLE001 (re-raised below, in this thread)
                errors[k] = e

    helper = threading.Thread(target=run, args=(range(1, len(reads), 2),), daemon=True)
    helper.start()
    try:
        run(range(0, len(reads), 2))
    finally:
        helper.join()
    for e in errors:
        if e is not None:
            raise e
    return out


def write_png(path, img: np.ndarray) -> None:
    """uint8 RGB [H, W, 3], uint8/uint16 gray [H, W]."""
    import cv2

    img = np.asarray(img)
    if img.ndim == 3:
        img = img[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise FormatError(f"{path}: PNG encoding failed")
    Path(path).write_bytes(buf.tobytes())


def read_png(path, dtype=None) -> np.ndarray:
    """Read a PNG (or JPEG) as stored: RGB uint8 [H, W, 3] or gray uint8/uint16 [H, W]. An alpha
    channel is dropped; a grey + alpha image becomes grey."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: image not found")
    with quiet_native_output():  # libpng / libjpeg print their own complaints about corrupt files
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise FormatError(f"{path}: unreadable image (corrupt, truncated or not an image)")
    if img.ndim == 3 and img.shape[2] == 2:  # grey + alpha
        img = img[..., 0]
    elif img.ndim == 3:
        if img.shape[2] < 3:
            raise FormatError(f"{path}: image with {img.shape[2]} channels")
        img = img[..., :3][..., ::-1]
    img = np.ascontiguousarray(img)
    if dtype is not None and img.dtype != np.dtype(dtype):
        raise FormatError(f"{path}: expected {np.dtype(dtype)} pixels, found {img.dtype}")
    return img


def read_color(path) -> np.ndarray:
    """A colour frame as uint8 RGB [H, W, 3]: a single-channel 8-bit image is repeated into R = G = B,
    alpha is dropped; anything else (16-bit colour, a 2-D label image stored as 16-bit) is refused."""
    img = read_png(path)
    if img.dtype != np.uint8:
        raise FormatError(f"{path}: colour frames must be 8-bit, found {img.dtype} pixels")
    return np.ascontiguousarray(np.repeat(img[..., None], 3, 2)) if img.ndim == 2 else img


def read_mask_image(path) -> np.ndarray:
    """A mask (0 = off, anything else on): uint8 [H, W], one channel."""
    img = read_png(path, np.uint8)
    if img.ndim != 2:
        raise FormatError(f"{path}: a mask must have one channel, found {img.shape[2]}")
    return img


def read_label_image(path) -> np.ndarray:
    """A label image (instance or class ids): uint16 [H, W], one channel."""
    img = read_png(path, np.uint16)
    if img.ndim != 2:
        raise FormatError(f"{path}: label images must have one channel, found {img.shape[2]}")
    return img
