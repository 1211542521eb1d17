"""3D-2D correspondences and their CSV file.

File format (UTF-8, comma separated, one header line):

    image,plane,X,Y,Z,u,v

`image` names the image (any text), `plane` labels the target face (may be empty, or the column
may be absent), X, Y, Z are in metres in the target frame and u, v in pixels with (0, 0) the
centre of the top-left pixel. Rows of one image need not be contiguous.
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np

from calib.errors import InputError
from calib.io.atomic import atomic_write_text
from calib.io.csvfile import csv_rows, read_text

REQUIRED = ("image", "X", "Y", "Z", "u", "v")
OPTIONAL = ("plane",)
HEADER = ("image", "plane", "X", "Y", "Z", "u", "v")


@dataclass(frozen=True)
class Correspondences:
    image: np.ndarray  # (N,) str
    plane: np.ndarray  # (N,) str, '' where unlabelled
    points: np.ndarray  # (N, 3) metres, target frame
    pixels: np.ndarray  # (N, 2) pixels

    def __post_init__(self):
        n = len(self.image)
        shapes = (self.plane.shape, self.points.shape, self.pixels.shape)
        if shapes != ((n,), (n, 3), (n, 2)):
            raise ValueError(f"inconsistent correspondence arrays: image {self.image.shape}, plane "
                             f"{self.plane.shape}, points {self.points.shape}, pixels {self.pixels.shape}")

    def __len__(self) -> int:
        return len(self.image)

    def by_image(self) -> dict[str, np.ndarray]:
        """Row indices per image, in order of first appearance."""
        out: dict[str, list[int]] = {}
        for i, name in enumerate(self.image):
            out.setdefault(str(name), []).append(i)
        return {k: np.array(v) for k, v in out.items()}

    def validate(self, width: int | None = None, height: int | None = None, margin_px: float = 2.0) -> None:
        """Raise InputError for non-finite values, duplicate rows or pixels outside the image."""
        bad = ~(np.isfinite(self.points).all(axis=1) & np.isfinite(self.pixels).all(axis=1))
        if bad.any():
            raise InputError(f"non-finite value (NaN or inf) in data row {int(np.argmax(bad)) + 1}")
        keys = {}
        for i in range(len(self)):
            key = (str(self.image[i]), *self.points[i], *self.pixels[i])
            if key in keys:
                raise InputError(f"duplicate row: data rows {keys[key] + 1} and {i + 1} are identical")
            keys[key] = i
        if width is not None and height is not None:
            u, v = self.pixels[:, 0], self.pixels[:, 1]
            out = (u < -0.5 - margin_px) | (u > width - 0.5 + margin_px) | (v < -0.5 - margin_px) | (v > height - 0.5 + margin_px)
            if out.any():
                i = int(np.argmax(out))
                raise InputError(f"pixel ({u[i]:.1f}, {v[i]:.1f}) in data row {i + 1} (image {self.image[i]}) "
                                 f"lies outside the {width} x {height} image")


def read_csv(path) -> Correspondences:
    """Read a correspondence CSV; raises InputError with a one-line message for any problem."""
    return parse_csv(read_text(path, "correspondences"), str(path))


def parse_csv(text: str, name: str = "<csv>") -> Correspondences:
    images, planes, nums = [], [], []
    for lineno, row in csv_rows(text, name, REQUIRED, OPTIONAL):
        try:
            nums.append([float(row[c]) for c in ("X", "Y", "Z", "u", "v")])
        except ValueError:
            raise InputError(f"{name} line {lineno}: non-numeric value in X, Y, Z, u or v") from None
        if not row["image"]:
            raise InputError(f"{name} line {lineno}: empty image name")
        images.append(row["image"])
        planes.append(row.get("plane", ""))
    a = np.array(nums)
    return Correspondences(np.array(images, dtype=object), np.array(planes, dtype=object), a[:, :3], a[:, 3:])


def write_csv(path, corr: Correspondences) -> None:
    """Write atomically (temporary file, then rename)."""

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(HEADER)
    for i in range(len(corr)):
        w.writerow([corr.image[i], corr.plane[i], *(repr(float(v)) for v in corr.points[i]),
                    *(repr(float(v)) for v in corr.pixels[i])])
    atomic_write_text(path, buf.getvalue())
