"""2D tracks: the pixels of one scene point in several images.

Tracks CSV (input of `omnisfm reconstruct --tracks`): header `image,track,u,v` with an optional
`plane` column (a face label that later stages keep, e.g. for plane measurement). `track` is an
integer id shared by the observations of one point; u, v in pixels, (0, 0) the centre of the
top-left pixel. One observation per (image, track).

`tracks_from_matches` builds tracks from pairwise matches by union-find, dropping tracks that
would observe one image twice (inconsistent matches).
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np

from calib.errors import InputError


@dataclass(frozen=True)
class Tracks:
    image: np.ndarray  # (M,) object str
    track: np.ndarray  # (M,) int
    pixels: np.ndarray  # (M, 2)
    plane: np.ndarray  # (M,) object str ('' when unlabelled)
    colors: np.ndarray | None = None  # (M, 3) uint8 sampled from the images, when known

    def __post_init__(self):
        m = len(self.image)
        if (self.track.shape, self.pixels.shape, self.plane.shape) != ((m,), (m, 2), (m,)):
            raise ValueError(f"inconsistent track arrays: image {self.image.shape}, track {self.track.shape}, "
                             f"pixels {self.pixels.shape}, plane {self.plane.shape}")

    def __len__(self) -> int:
        return len(self.image)

    def image_names(self) -> list[str]:
        return list(dict.fromkeys(str(i) for i in self.image))

    def subset(self, mask: np.ndarray) -> "Tracks":
        return Tracks(self.image[mask], self.track[mask], self.pixels[mask], self.plane[mask],
                      None if self.colors is None else self.colors[mask])


def read_tracks_csv(path) -> Tracks:
    """Read a tracks CSV; InputError with a one-line message for any problem."""
    from calib.io.csvfile import csv_rows, read_text

    name = str(path)
    images, tracks, uv, planes = [], [], [], []
    seen = set()
    for lineno, row in csv_rows(read_text(path, "tracks"), name, ("image", "track", "u", "v"), ("plane",)):
        try:
            t = int(row["track"])
            u, v = float(row["u"]), float(row["v"])
        except ValueError:
            raise InputError(f"{name} line {lineno}: track must be an integer and u, v numbers") from None
        if not (np.isfinite(u) and np.isfinite(v)):
            raise InputError(f"{name} line {lineno}: non-finite pixel")
        if not row["image"]:
            raise InputError(f"{name} line {lineno}: empty image name")
        if (row["image"], t) in seen:
            raise InputError(f"{name} line {lineno}: track {t} observed twice in image {row['image']}")
        seen.add((row["image"], t))
        images.append(row["image"])
        tracks.append(t)
        uv.append((u, v))
        planes.append(row.get("plane", ""))
    return Tracks(np.array(images, dtype=object), np.array(tracks, dtype=int), np.array(uv, float),
                  np.array(planes, dtype=object))


def write_tracks_csv(path, tracks: Tracks) -> None:
    from calib.io.atomic import atomic_write_text

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["image", "track", "u", "v", "plane"])
    for i in range(len(tracks)):
        w.writerow([tracks.image[i], int(tracks.track[i]), repr(float(tracks.pixels[i, 0])),
                    repr(float(tracks.pixels[i, 1])), tracks.plane[i]])
    atomic_write_text(path, buf.getvalue())


class _UnionFind:
    def __init__(self, n: int):
        self.parent = np.arange(n)

    def find(self, a: int) -> int:
        root = a
        while self.parent[root] != root:
            root = self.parent[root]
        while self.parent[a] != root:
            self.parent[a], a = root, self.parent[a]
        return root

    def union(self, a: int, b: int) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def tracks_from_matches(keypoints: dict[str, np.ndarray], matches: dict[tuple[str, str], np.ndarray],
                        colors: dict[str, np.ndarray] | None = None, min_length: int = 2) -> Tracks:
    """Union-find over pairwise matches.

    keypoints: image -> (K, 2) pixels; matches: (image_a, image_b) -> (L, 2) int indices into the
    keypoints of a and b; colors: image -> (K, 3) uint8. Tracks seen twice in one image are dropped.
    """
    names = list(keypoints)
    offset, start = {}, 0
    for n in names:
        offset[n] = start
        start += len(keypoints[n])
    uf = _UnionFind(start)
    for (a, b), m in matches.items():
        for i, j in np.asarray(m, dtype=int).reshape(-1, 2):
            uf.union(offset[a] + int(i), offset[b] + int(j))
    members: dict[int, list[tuple[str, int]]] = {}
    for n in names:
        for k in range(len(keypoints[n])):
            members.setdefault(uf.find(offset[n] + k), []).append((n, k))
    images, tracks, uv, cols = [], [], [], []
    tid = 0
    for group in members.values():
        imgs = [g[0] for g in group]
        if len(group) < min_length or len(set(imgs)) != len(imgs):
            continue
        for n, k in group:
            images.append(n)
            tracks.append(tid)
            uv.append(keypoints[n][k])
            cols.append(colors[n][k] if colors is not None else (128, 128, 128))
        tid += 1
    return Tracks(np.array(images, dtype=object), np.array(tracks, dtype=int), np.array(uv, float).reshape(-1, 2),
                  np.full(len(images), "", dtype=object), np.array(cols, dtype=np.uint8).reshape(-1, 3))
