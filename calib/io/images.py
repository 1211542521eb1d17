"""Image files: the one list of accepted file types, folder listing in natural order, reading.

IMAGE_SUFFIXES   the file types read as images (compared case-insensitively)
natural_key      sort key of a file name in natural order (digit runs by value: frame2 < frame10)
list_images      the images of a folder in natural order, or the given paths checked
read_image       one image as an 8-bit gray (H, W) or BGR (H, W, 3) array

Every bad input (missing folder or file, folder without images, unreadable image) raises
calib.errors.InputError with a one-line message.
"""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from calib.errors import InputError

__all__ = ["IMAGE_SUFFIXES", "natural_key", "list_images", "read_image"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".pnm", ".bmp", ".tif", ".tiff", ".webp")

_DIGITS = re.compile(r"(\d+)")


def natural_key(name) -> tuple:
    """Sort key of a name (str or path: its string) in natural order.

    The case-folded name is split into text and digit runs; digit runs compare by value, so
    "frame2" sorts before "frame10". Names equal under that comparison ("a01" and "a1", "A" and
    "a") are ordered by the name itself, so the order is total and repeatable."""
    s = str(name)
    parts = _DIGITS.split(s.casefold())  # text, digits, text, ...: odd positions are digits
    return tuple(int(p) if i % 2 else p for i, p in enumerate(parts)), s


def list_images(folder_or_paths) -> list[Path]:
    """The image files to read.

    A folder (str or Path): its files whose suffix is in IMAGE_SUFFIXES (any case), in natural
    order of their names (natural_key). A path to one file: that file. A sequence of paths: those
    files, in the given order. InputError for a missing folder or file, a folder without images
    or an empty sequence."""
    if isinstance(folder_or_paths, (str, Path)):
        p = Path(folder_or_paths)
        if p.is_dir():
            files = sorted((q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES),
                           key=lambda q: natural_key(q.name))
            if not files:
                raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in folder {p}")
            return files
        if not p.exists():
            raise InputError(f"no such image or folder: {p}")
        return [p]
    files = [Path(q) for q in folder_or_paths]
    if not files:
        raise InputError("no images given")
    for q in files:
        if not q.is_file():
            raise InputError(f"no such image: {q}")
    return files


def read_image(path, gray: bool) -> np.ndarray:
    """The image at `path` as uint8: (H, W) when gray, else BGR (H, W, 3) (OpenCV's decoding:
    colour images are converted to gray, gray ones to three equal channels). InputError when the
    file is missing, empty or not an image OpenCV can decode."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise InputError(f"cannot read image {path}")
    return img
