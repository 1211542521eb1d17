"""Results of the detection: ImageDetection (one image) and DetectionReport (a set of images).

Pixels are (u, v) with (0, 0) the centre of the top-left pixel; target points are in metres in
the target frame (calib.targets).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ImageDetection", "DetectionReport"]


@dataclass
class ImageDetection:
    """Corners found in one image (ids, pixels (n, 2), target points (n, 3), face labels) and
    why an image was unusable (status != 'ok')."""

    name: str
    path: str = ""
    status: str = "ok"  # ok | unreadable | nothing detected
    message: str = ""
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    labels: np.ndarray = field(default_factory=lambda: np.zeros(0, object))
    marker_corners: list = field(default_factory=list)  # marker corners (4, 2) each, ArUco's order
    marker_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    notes: list = field(default_factory=list)
    mask_circle: tuple | None = None  # (cx, cy, radius) in pixels of the mirror rim, if known

    @property
    def n_corners(self) -> int:
        return int(len(self.ids))

    def per_face(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for lab in self.labels:
            out[str(lab)] = out.get(str(lab), 0) + 1
        return out


@dataclass
class DetectionReport:
    """Per image: how many corners were found (per face) or why it was unusable."""

    images: list[ImageDetection]
    target: str
    mask: str

    @property
    def n_usable(self) -> int:
        return sum(1 for d in self.images if d.status == "ok")

    def lines(self) -> list[str]:
        out = []
        for d in self.images:
            if d.status == "ok":
                faces = ", ".join(f"{k} {v}" for k, v in d.per_face().items())
                extra = f"; {'; '.join(d.notes)}" if d.notes else ""
                out.append(f"{d.name}: {d.n_corners} corners ({faces}){extra}")
            else:
                out.append(f"{d.name}: unusable, {d.status}" + (f" ({d.message})" if d.message else ""))
        return out

    def __str__(self) -> str:
        head = f"target {self.target}, mask {self.mask}: {self.n_usable} of {len(self.images)} images usable"
        return "\n".join([head] + ["  " + s for s in self.lines()])

    def as_dict(self) -> dict:
        return {"target": self.target, "mask": self.mask,
                "images": {d.name: {"status": d.status, "n_corners": d.n_corners, "per_face": d.per_face(),
                                    **({"message": d.message} if d.message else {}),
                                    **({"notes": list(d.notes)} if d.notes else {})}
                           for d in self.images}}
