"""The generic correspondence file (Ramalingam and Sturm 2017: for every pixel, the points it sees on
several calibration objects).

CSV, UTF-8, header ``sample,view,X,Y,Z`` with optional ``u,v``:

    sample  int    sample (pixel) id; the rows sharing it are the points one pixel sees
    view    int    view (object pose) id; each row's point is in that view's object frame
    X,Y,Z   float  the object point, metres; a planar object has Z = 0 in every row
    u,v     float  optional: the sample's pixel (equal in all its rows); without them the
                   samples get the pixels (k, 0), k their rank in sorted sample-id order

Every sample must be seen in every view (the algorithms of the generic calibration need each
sample in each view; a partial sample is an error, not silently dropped), in at least
``min_views`` views (3 by default: the non-central and planar algorithms need three). Points are
returned as (n, V, 3) with samples in increasing id order and views in increasing id order.
Bad input raises calib.errors.InputError with one line naming the line or sample: a bad header, a
field that is not a number, NaN or infinity, a repeated (sample, view), a sample seen once, a
sample missing a view, fewer views than needed, mixed planar (all Z = 0) and 3D views, pixels that
differ between the rows of a sample.

``write_correspondences`` writes the same format atomically (calib.io.atomic), numbers in their
shortest round-trip form.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calib.errors import InputError
from calib.io.atomic import atomic_write_text
from calib.io.csvfile import csv_rows, read_text

__all__ = ["HEADER", "GenericCorrespondences", "read_correspondences", "parse_correspondences",
           "write_correspondences"]

HEADER = ("sample", "view", "X", "Y", "Z")
OPTIONAL = ("u", "v")


@dataclass(frozen=True)
class GenericCorrespondences:
    """points (n, V, 3) metres, each view's object frame; samples (n,) and views (V,) the ids;
    pixels (n, 2) (from u, v, or (k, 0) when the file has none); has_pixels: the file had u, v;
    planar: every Z is 0."""

    points: np.ndarray
    samples: np.ndarray
    views: np.ndarray
    pixels: np.ndarray
    has_pixels: bool
    planar: bool


def _int(text: str, name: str, lineno: int, col: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise InputError(f"{name} line {lineno}: {col} {text!r} is not an integer") from None


def _float(text: str, name: str, lineno: int, col: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise InputError(f"{name} line {lineno}: {col} {text!r} is not a number") from None
    if not math.isfinite(x):
        raise InputError(f"{name} line {lineno}: {col} is {text!r}, not a finite number")
    return x


def parse_correspondences(text: str, name: str = "correspondences", *, min_views: int = 3) -> GenericCorrespondences:
    """Parse the text of a correspondence file (see the module docstring)."""
    rows = csv_rows(text, name, HEADER, OPTIONAL)
    has_uv = "u" in rows[0][1]
    if has_uv != ("v" in rows[0][1]):
        raise InputError(f"{name}: columns u and v go together")
    table: dict[int, dict[int, tuple[float, float, float]]] = {}
    pix: dict[int, tuple[float, float]] = {}
    for lineno, r in rows:
        s = _int(r["sample"], name, lineno, "sample")
        v = _int(r["view"], name, lineno, "view")
        X = tuple(_float(r[c], name, lineno, c) for c in ("X", "Y", "Z"))
        views = table.setdefault(s, {})
        if v in views:
            raise InputError(f"{name} line {lineno}: sample {s} has view {v} twice")
        views[v] = X
        if has_uv:
            uv = (_float(r["u"], name, lineno, "u"), _float(r["v"], name, lineno, "v"))
            if pix.setdefault(s, uv) != uv:
                raise InputError(f"{name} line {lineno}: sample {s} has pixel {uv}, earlier {pix[s]}")
    all_views = sorted({v for vs in table.values() for v in vs})
    if len(all_views) < min_views:
        raise InputError(f"{name}: {len(all_views)} view(s) {all_views}; the generic algorithms need at least "
                         f"{min_views}")
    samples = sorted(table)
    for s in samples:
        if len(table[s]) == 1:
            raise InputError(f"{name}: sample {s} is seen in one view only (view {next(iter(table[s]))}); "
                             "a sample needs a point in every view")
        missing = [v for v in all_views if v not in table[s]]
        if missing:
            raise InputError(f"{name}: sample {s} misses view(s) {missing}; every sample needs a point in "
                             f"every view ({len(all_views)} views)")
    P = np.array([[table[s][v] for v in all_views] for s in samples], dtype=float)
    flat = np.all(P[:, :, 2] == 0.0, axis=0)
    if np.any(flat) and not np.all(flat):
        raise InputError(f"{name}: mixed planar views (Z = 0 in every row: views "
                         f"{[all_views[i] for i in np.flatnonzero(flat)]}) and 3D views "
                         f"{[all_views[i] for i in np.flatnonzero(~flat)]}")
    if has_uv:
        px = np.array([pix[s] for s in samples], dtype=float)
    else:
        px = np.stack([np.arange(len(samples), dtype=float), np.zeros(len(samples))], axis=1)
    return GenericCorrespondences(points=P, samples=np.array(samples), views=np.array(all_views),
                                  pixels=px, has_pixels=has_uv, planar=bool(np.all(flat)))


def read_correspondences(path, *, min_views: int = 3) -> GenericCorrespondences:
    """Read a correspondence file (see the module docstring); InputError on bad input."""
    return parse_correspondences(read_text(path, "correspondence file"), str(path), min_views=min_views)


def write_correspondences(path, points: np.ndarray, *, samples=None, views=None, pixels=None) -> None:
    """Write points (n, V, 3) (metres, each view's object frame) atomically; samples (n,) and views
    (V,) integer ids (default 0..n-1, 0..V-1); pixels (n, 2) adds the u, v columns."""
    P = np.asarray(points, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[0] < 1 or P.shape[1] < 1:
        raise InputError(f"write_correspondences: points must be (n, V, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"write_correspondences: points {P.shape} contain non-finite values")
    n, V, _ = P.shape
    s_ids = np.arange(n) if samples is None else np.asarray(samples)
    v_ids = np.arange(V) if views is None else np.asarray(views)
    if s_ids.shape != (n,) or v_ids.shape != (V,):
        raise InputError(f"write_correspondences: samples {s_ids.shape} / views {v_ids.shape} do not match "
                         f"points {P.shape}")
    px = None if pixels is None else np.asarray(pixels, dtype=float)
    if px is not None and px.shape != (n, 2):
        raise InputError(f"write_correspondences: pixels must be ({n}, 2), got {px.shape}")
    head = ",".join(HEADER + (OPTIONAL if px is not None else ()))
    lines = [head]
    for i in range(n):
        tail = f",{float(px[i, 0])!r},{float(px[i, 1])!r}" if px is not None else ""
        for j in range(V):
            x, y, z = (float(c) for c in P[i, j])
            lines.append(f"{int(s_ids[i])},{int(v_ids[j])},{x!r},{y!r},{z!r}{tail}")
    atomic_write_text(path, "\n".join(lines) + "\n")
