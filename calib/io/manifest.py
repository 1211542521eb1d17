"""The data-set manifests of the repository's `datasets/` folder (see its README).

`datasets/real/NAME.yaml` describes a real image set kept outside the repository (under the data
root: `../shared/datasets` beside the repository, or the folder named by `OMNISFM_DATASETS`);
`datasets/synthetic/NAME.yaml` describes a synthetic benchmark scene and the library function
that builds it.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from calib.errors import InputError

__all__ = ["RealSet", "SyntheticScene", "manifest_root", "data_root", "real_sets", "real_set", "synthetic_scenes"]

_REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class RealSet:
    name: str
    folder: str  # under the data root
    camera_kind: str  # "catadioptric" or "fisheye"
    camera: str
    board: str  # inline target spec (calib.targets)
    scene: str
    source: str
    licence: str
    n_images: int
    width: int
    height: int
    good_for: tuple[str, ...] = ()
    subfolders: tuple[str, ...] = ()
    board_note: str = ""

    def path(self, root: Path | None = None) -> Path:
        """The set's folder under the data root (it may not exist: callers skip then)."""
        return (data_root() if root is None else Path(root)) / self.folder


@dataclass(frozen=True)
class SyntheticScene:
    name: str
    kind: str
    description: str
    builder: str  # dotted path of the library function that builds it
    parameters: dict = field(default_factory=dict)


def manifest_root() -> Path:
    """The repository's `datasets/` folder; InputError when the package is not run from a
    checkout (a wheel does not carry the manifests)."""
    root = _REPO / "datasets"
    if not (root / "real").is_dir():
        raise InputError(f"no data-set manifests at {root} (they live in a checkout of the repository)")
    return root


def data_root() -> Path:
    """Where the real image sets are: $OMNISFM_DATASETS, else ../shared/datasets beside the
    repository."""
    env = os.environ.get("OMNISFM_DATASETS")
    return Path(env) if env else _REPO.parent / "shared" / "datasets"


def _load(path: Path) -> dict:
    try:
        d = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as e:
        raise InputError(f"cannot read manifest {path}: {' '.join(str(e).split())}") from None
    if not isinstance(d, dict) or "name" not in d:
        raise InputError(f"manifest {path} is not a mapping with a name")
    return d


def _real(d: dict, path: Path) -> RealSet:
    try:
        cam, im = d["camera"], d["images"]
        return RealSet(name=str(d["name"]), folder=str(d["folder"]), camera_kind=str(cam["kind"]),
                       camera=str(cam["description"]), board=str(d["board"]), scene=str(d["scene"]),
                       source=str(d["source"]), licence=str(d["licence"]), n_images=int(im["count"]),
                       width=int(im["width"]), height=int(im["height"]),
                       good_for=tuple(str(g) for g in d.get("good_for", ())),
                       subfolders=tuple(str(s) for s in d.get("subfolders", ())),
                       board_note=str(d.get("board_note", "")))
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"manifest {path}: missing or bad field {e}") from None


def real_sets() -> dict[str, RealSet]:
    """All real-set manifests by name, sorted."""
    root = manifest_root() / "real"
    return {s.name: s for s in (_real(_load(p), p) for p in sorted(root.glob("*.yaml")))}


def real_set(name: str) -> RealSet:
    sets = real_sets()
    if name not in sets:
        raise InputError(f"no data set named {name!r}; known: {', '.join(sets)}")
    return sets[name]


def synthetic_scenes() -> dict[str, SyntheticScene]:
    """All synthetic-scene manifests by name, sorted."""
    out = {}
    for p in sorted((manifest_root() / "synthetic").glob("*.yaml")):
        d = _load(p)
        try:
            out[d["name"]] = SyntheticScene(name=str(d["name"]), kind=str(d["kind"]), description=str(d["description"]),
                                            builder=str(d["builder"]), parameters=dict(d.get("parameters") or {}))
        except (KeyError, TypeError) as e:
            raise InputError(f"manifest {p}: missing or bad field {e}") from None
    return out
