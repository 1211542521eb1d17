"""Calibration targets: planar boards, multi-face corner targets and surveyed point lists.

A target is a set of *faces*. Each face carries one pattern (a checkerboard, a ChArUco board or a
free list of points) in its own *face frame* and a pose `target_from_face` in the *target frame*
(the frame of the 3D points written to the correspondence CSV, metres):

    X_target = R_target_from_face @ X_face + t_target_from_face

Face frame of a board (as OpenCV's boards and the printed image): origin at the outer corner of
the top-left square, x to the right along the columns, y down along the rows, z into the board
(the board is seen from z < 0). Inner corner (i, j) (column i, row j, from 0) lies at
((i + 1) s, (j + 1) s, 0) for square size s. The top-left square is black for checkerboards; for
ChArUco boards the layout is OpenCV's (cv2.aruco.CharucoBoard, non-legacy pattern).

Every corner has an integer *id*, unique over the whole target: the corners of a board face get
`first_corner_id + j * n_cols + i` (n_cols inner corners per row, row-major as OpenCV reports
them); `first_corner_id` defaults to the next id after the previous face. Points faces list
their ids explicitly.

Loading: `load_target(name_or_path)` accepts
  * a shipped name: `corner-charuco` (DEFAULT_TARGET), `corner-checkerboard`, or any other
    `calib/targets/<name>.yaml`;
  * a path to a YAML file (format below);
  * an inline spec for one planar board (lengths in metres):
      `checkerboard:COLSxROWS:SQUARE`               inner corners, e.g. `checkerboard:8x6:0.0244`
      `charuco:COLSxROWS:SQUARE:MARKER:DICT`        squares, e.g. `charuco:7x5:0.04:0.03:DICT_5X5_100`
    The face is labelled `board`, target frame = face frame.

YAML format (one mapping):

    name: my-target                 # optional, default: the file name without .yaml
    description: free text          # optional
    faces:                          # list of one or more faces
      - label: x0                   # required, unique, used in the CSV `plane` column
        type: charuco               # checkerboard | charuco | points
        squares: [7, 7]             # charuco: number of squares (cols, rows), both >= 2
        square: 0.065               # charuco / checkerboard: square size (m)
        marker: 0.048               # charuco: marker side (m), < square
        dictionary: DICT_4X4_250    # charuco: an OpenCV predefined dictionary name
        first_marker_id: 0          # charuco, optional: ids first_marker_id.. (default: after
                                    #   the previous ChArUco face with the same dictionary)
        first_corner_id: 0          # board faces, optional (see above)
        margin: 0.02                # optional white border around the squares (m), default
                                    #   one square; used for rendering and printing
        target_from_face:           # optional, default identity
          R: [[0, 0, -1], [0, 1, 0], [1, 0, 0]]   # rotation matrix (rows), or
          # rvec: [0, 0, 0]                       # a rotation vector (radians), not both
          t: [0, 0, 0]              # metres
      - label: floor
        type: checkerboard
        corners: [8, 6]             # checkerboard: inner corners (cols, rows), both >= 2
        square: 0.0244
      - label: survey
        type: points
        points:                     # points: [id, x, y, z] rows in the face frame (m)
          - [100, 0.0, 0.0, 0.0]
          - [101, 0.1, 0.0, 0.02]

Errors (missing keys, wrong types, unknown dictionary, overlapping marker or corner ids, unknown
keys) raise calib.correspondences.InputError with one line naming the file and the problem.

Printing: `render_board_images(target, dpi)` gives one image per face, each at the true size at
`dpi`; `render_printable(target, out_path, dpi)` writes one PNG with the faces laid out side by
side (atomically). Checkerboards with an even x even or odd x odd number of squares have a
180-degree ordering ambiguity at detection (see calib.detect); prefer one odd and one even count
or ChArUco boards.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from calib.errors import InputError
from calib.io.atomic import atomic_write_bytes

TARGETS_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_TARGET = "corner-charuco"
FACE_TYPES = ("checkerboard", "charuco", "points")
_FACE_KEYS = {
    "checkerboard": {"label", "type", "corners", "square", "margin", "first_corner_id", "target_from_face"},
    "charuco": {"label", "type", "squares", "square", "marker", "dictionary", "first_marker_id",
                "first_corner_id", "margin", "target_from_face"},
    "points": {"label", "type", "points", "target_from_face"},
}


def _rodrigues(rvec: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(rvec))
    if theta < 1e-15:
        return np.eye(3)
    k = rvec / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def dictionary_by_name(name: str):
    """The OpenCV predefined ArUco dictionary `name` (e.g. DICT_4X4_250); ValueError if unknown."""
    import cv2

    attr = getattr(cv2.aruco, str(name), None) if str(name).startswith("DICT_") else None
    if not isinstance(attr, int):
        raise InputError(f"unknown ArUco dictionary {name!r} (use an OpenCV name such as DICT_4X4_250)")
    return cv2.aruco.getPredefinedDictionary(attr)


@dataclass(frozen=True, eq=False)
class Face:
    """One face of a target: a pattern in the face frame and its pose in the target frame."""

    label: str
    kind: str  # checkerboard | charuco | points
    R_target_from_face: np.ndarray
    t_target_from_face: np.ndarray
    corner_ids: np.ndarray  # (n,) int
    corners_face: np.ndarray  # (n, 3) face frame, metres
    cols: int = 0  # checkerboard: inner corners per row; charuco: squares per row
    rows: int = 0
    square: float = 0.0
    marker: float = 0.0
    dictionary: str = ""
    marker_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # charuco
    margin: float = 0.0

    @property
    def corners_target(self) -> np.ndarray:
        """Corner points in the target frame (n, 3)."""
        return self.corners_face @ self.R_target_from_face.T + self.t_target_from_face

    @property
    def n_squares(self) -> tuple[int, int]:
        """Squares (cols, rows) of a board face."""
        if self.kind == "checkerboard":
            return self.cols + 1, self.rows + 1
        return self.cols, self.rows

    @property
    def corner_grid(self) -> tuple[int, int]:
        """Inner corners (cols, rows) of a board face."""
        sc, sr = self.n_squares
        return sc - 1, sr - 1

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the sheet (squares plus margin) in the face frame."""
        if self.kind == "points":
            p = self.corners_face
            return float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max())
        sc, sr = self.n_squares
        m = self.margin
        return -m, sc * self.square + m, -m, sr * self.square + m

    def charuco_board(self):
        """The cv2.aruco.CharucoBoard of a ChArUco face."""
        import cv2

        if self.kind != "charuco":
            raise ValueError(f"face {self.label} is not a ChArUco board")
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker,
                                      dictionary_by_name(self.dictionary),
                                      np.asarray(self.marker_ids, dtype=np.int32))

    def pattern_image(self, px_per_square: int = 100) -> np.ndarray:
        """uint8 image of the squares area only (no margin), px_per_square pixels per square;
        pixel boundaries coincide with square boundaries. Not for points faces."""
        sc, sr = self.n_squares
        if self.kind == "checkerboard":
            j, i = np.mgrid[0:sr * px_per_square, 0:sc * px_per_square] // px_per_square
            return np.where((i + j) % 2 == 0, 0, 255).astype(np.uint8)
        if self.kind == "charuco":
            img = self.charuco_board().generateImage((sc * px_per_square, sr * px_per_square),
                                                     marginSize=0, borderBits=1)
            return np.asarray(img, dtype=np.uint8)
        raise ValueError(f"face {self.label} ({self.kind}) has no printable pattern")

    def texture(self, px_per_square: int = 100) -> tuple[np.ndarray, float, float, float]:
        """The whole sheet (pattern plus white margin) as uint8 image and its mapping:
        (image, x0, y0, texels per metre) with texel (r, c) covering
        [x0 + c / tpm, x0 + (c + 1) / tpm] x [y0 + r / tpm, ...]. Margins are rounded to whole
        texels so that square boundaries stay on texel boundaries."""
        pat = self.pattern_image(px_per_square)
        tpm = px_per_square / self.square
        mpx = int(round(self.margin * tpm))
        img = np.full((pat.shape[0] + 2 * mpx, pat.shape[1] + 2 * mpx), 255, np.uint8)
        img[mpx:mpx + pat.shape[0], mpx:mpx + pat.shape[1]] = pat
        return img, -mpx / tpm, -mpx / tpm, tpm


@dataclass(frozen=True, eq=False)
class Target:
    """A calibration target: faces and, over all faces, corner ids, face labels and 3D points."""

    name: str
    faces: tuple[Face, ...]
    source: str = ""
    description: str = ""

    @property
    def ids(self) -> np.ndarray:
        return np.concatenate([f.corner_ids for f in self.faces])

    @property
    def labels(self) -> np.ndarray:
        return np.concatenate([np.full(len(f.corner_ids), f.label, dtype=object) for f in self.faces])

    @property
    def points(self) -> np.ndarray:
        """(N, 3) corner points in the target frame, in the order of `ids`."""
        return np.vstack([f.corners_target for f in self.faces])

    def face(self, label: str) -> Face:
        for f in self.faces:
            if f.label == label:
                return f
        raise KeyError(label)

    def lookup(self, ids) -> tuple[np.ndarray, np.ndarray]:
        """Target points (n, 3) and face labels (n,) of corner ids (KeyError for unknown ids)."""
        table = {int(i): k for k, i in enumerate(self.ids)}
        idx = np.array([table[int(i)] for i in np.asarray(ids).ravel()], dtype=int)
        return self.points[idx].reshape(-1, 3), self.labels[idx]

    @property
    def is_default(self) -> bool:
        return self.name == DEFAULT_TARGET


# ---------------------------------------------------------------------------------- parsing


class _Err:
    def __init__(self, where: str):
        self.where = where

    def __call__(self, msg: str) -> InputError:
        return InputError(f"target {self.where}: {msg}")


def _num(v, what, err, positive=True) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise err(f"{what} must be a number, got {v!r}")
    if positive and v <= 0:
        raise err(f"{what} must be positive, got {v!r}")
    return float(v)


def _int(v, what, err, minimum=None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise err(f"{what} must be an integer, got {v!r}")
    if minimum is not None and v < minimum:
        raise err(f"{what} must be >= {minimum}, got {v}")
    return int(v)


def _pair(v, what, err, minimum=2) -> tuple[int, int]:
    if isinstance(v, str) and re.fullmatch(r"\s*\d+\s*[xX]\s*\d+\s*", v):
        v = [int(s) for s in re.split(r"[xX]", v)]
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise err(f"{what} must be a pair [cols, rows], got {v!r}")
    return _int(v[0], f"{what} cols", err, minimum), _int(v[1], f"{what} rows", err, minimum)


def _pose(d, err) -> tuple[np.ndarray, np.ndarray]:
    if d is None:
        return np.eye(3), np.zeros(3)
    if not isinstance(d, dict):
        raise err("target_from_face must be a mapping with R (or rvec) and t")
    unknown = set(d) - {"R", "rvec", "t"}
    if unknown:
        raise err(f"target_from_face: unknown key(s) {', '.join(sorted(map(str, unknown)))}")
    if "R" in d and "rvec" in d:
        raise err("target_from_face: give R or rvec, not both")
    try:
        if "R" in d:
            R = np.array(d["R"], dtype=float)
            if R.shape != (3, 3) or not np.all(np.isfinite(R)):
                raise ValueError
            if not (np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0):
                raise err("target_from_face: R is not a rotation matrix (orthonormal, det +1)")
            U, _, Vt = np.linalg.svd(R)
            R = U @ Vt
        elif "rvec" in d:
            rv = np.array(d["rvec"], dtype=float)
            if rv.shape != (3,) or not np.all(np.isfinite(rv)):
                raise ValueError
            R = _rodrigues(rv)
        else:
            R = np.eye(3)
        t = np.array(d.get("t", [0, 0, 0]), dtype=float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError
    except InputError:
        raise
    except (TypeError, ValueError):
        raise err("target_from_face: R must be 3x3, rvec and t 3 finite numbers") from None
    return R, t


def _board_corners(cols: int, rows: int, square: float) -> np.ndarray:
    j, i = np.mgrid[0:rows, 0:cols]
    return np.c_[(i.ravel() + 1) * square, (j.ravel() + 1) * square, np.zeros(cols * rows)]


def _parse_face(d, k, err, next_corner: int, next_marker: dict) -> Face:
    if not isinstance(d, dict):
        raise err(f"face {k + 1} must be a mapping, got {type(d).__name__}")
    if "label" not in d:
        raise err(f"face {k + 1}: missing key 'label'")
    label = d["label"]
    if not isinstance(label, (str, int)) or isinstance(label, bool) or not str(label).strip():
        raise err(f"face {k + 1}: label must be a non-empty string")
    label = str(label).strip()
    if "," in label or "\n" in label:
        raise err(f"face {label}: label must not contain commas or newlines")
    kind = d.get("type")
    if kind not in FACE_TYPES:
        raise err(f"face {label}: 'type' must be one of {', '.join(FACE_TYPES)}, got {kind!r}")
    unknown = set(d) - _FACE_KEYS[kind]
    if unknown:
        raise err(f"face {label}: unknown key(s) {', '.join(sorted(map(str, unknown)))} for type {kind}")

    def need(key):
        if key not in d:
            raise err(f"face {label}: missing key '{key}' (type {kind})")
        return d[key]

    R, t = _pose(d.get("target_from_face"), lambda m: err(f"face {label}: {m}"))
    fe = lambda m: err(f"face {label}: {m}")  # noqa: E731
    if kind == "points":
        rows = need("points")
        if not isinstance(rows, list) or not rows:
            raise fe("points must be a non-empty list of [id, x, y, z]")
        ids, pts = [], []
        for r, row in enumerate(rows):
            if not isinstance(row, (list, tuple)) or len(row) != 4:
                raise fe(f"points row {r + 1} must be [id, x, y, z], got {row!r}")
            ids.append(_int(row[0], f"points row {r + 1} id", fe, 0))
            pts.append([_num(v, f"points row {r + 1} coordinate", fe, positive=False) for v in row[1:]])
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise fe(f"point id {dup} appears more than once")
        return Face(label, kind, R, t, np.array(ids, int), np.array(pts, float))

    square = _num(need("square"), "square", fe)
    if kind == "checkerboard":
        cols, rows = _pair(need("corners"), "corners", fe)
        grid = (cols, rows)
        marker, dict_name, marker_ids = 0.0, "", np.zeros(0, int)
    else:
        cols, rows = _pair(need("squares"), "squares", fe)
        grid = (cols - 1, rows - 1)
        marker = _num(need("marker"), "marker", fe)
        if marker >= square:
            raise fe(f"marker ({marker}) must be smaller than square ({square})")
        dict_name = need("dictionary")
        if not isinstance(dict_name, str):
            raise fe(f"dictionary must be a name such as DICT_4X4_250, got {dict_name!r}")
        try:
            dictionary = dictionary_by_name(dict_name)
        except ValueError as e:
            raise fe(str(e)) from None
        n_markers = (cols * rows) // 2
        first = d.get("first_marker_id", next_marker.get(dict_name, 0))
        first = _int(first, "first_marker_id", fe, 0)
        n_dict = int(dictionary.bytesList.shape[0])
        if first + n_markers > n_dict:
            raise fe(f"needs marker ids {first}..{first + n_markers - 1} but {dict_name} has only {n_dict} markers")
        marker_ids = np.arange(first, first + n_markers)
        next_marker[dict_name] = first + n_markers
    margin = _num(d.get("margin", square), "margin", fe, positive=False)
    if margin < 0:
        raise fe(f"margin must be >= 0, got {margin}")
    first_corner = _int(d.get("first_corner_id", next_corner), "first_corner_id", fe, 0)
    n = grid[0] * grid[1]
    return Face(label, kind, R, t, np.arange(first_corner, first_corner + n), _board_corners(*grid, square),
                cols=cols, rows=rows, square=square, marker=marker, dictionary=dict_name,
                marker_ids=marker_ids, margin=margin)


def target_from_dict(d, where: str = "<target>", name: str | None = None) -> Target:
    """Build a Target from a parsed YAML mapping; InputError naming `where` for any problem."""
    err = _Err(where)
    if not isinstance(d, dict):
        raise err("the file must hold a mapping with a 'faces' list")
    unknown = set(d) - {"name", "description", "faces"}
    if unknown:
        raise err(f"unknown top-level key(s) {', '.join(sorted(map(str, unknown)))}")
    if "faces" not in d:
        raise err("missing key 'faces'")
    faces_d = d["faces"]
    if not isinstance(faces_d, list) or not faces_d:
        raise err("'faces' must be a non-empty list")
    faces: list[Face] = []
    next_corner, next_marker = 0, {}
    for k, fd in enumerate(faces_d):
        f = _parse_face(fd, k, err, next_corner, next_marker)
        faces.append(f)
        if len(f.corner_ids):
            next_corner = max(next_corner, int(f.corner_ids.max()) + 1)
    labels = [f.label for f in faces]
    for lab in labels:
        if labels.count(lab) > 1:
            raise err(f"face label {lab!r} is used more than once")
    seen: dict[int, str] = {}
    for f in faces:
        for i in f.corner_ids:
            if int(i) in seen:
                raise err(f"corner id {int(i)} of face {f.label} overlaps face {seen[int(i)]}")
            seen[int(i)] = f.label
    seen_m: dict[tuple[str, int], str] = {}
    for f in faces:
        for i in f.marker_ids:
            key = (f.dictionary, int(i))
            if key in seen_m:
                raise err(f"marker id {int(i)} ({f.dictionary}) of face {f.label} overlaps face {seen_m[key]}")
            seen_m[key] = f.label
    tname = d.get("name", name or Path(where).stem)
    if not isinstance(tname, str):
        raise err("name must be a string")
    desc = d.get("description", "")
    return Target(tname, tuple(faces), source=where, description=str(desc))


_INLINE = re.compile(r"^(checkerboard|charuco):(.*)$")


def parse_inline(spec: str) -> Target:
    """`checkerboard:COLSxROWS:SQUARE` (inner corners) or `charuco:COLSxROWS:SQUARE:MARKER:DICT`
    (squares), lengths in metres."""
    m = _INLINE.match(spec.strip())
    if not m:
        raise InputError(f"target {spec}: not an inline spec (checkerboard:COLSxROWS:SQUARE or "
                         "charuco:COLSxROWS:SQUARE:MARKER:DICT)")
    kind, rest = m.group(1), m.group(2).split(":")
    want = 2 if kind == "checkerboard" else 4
    if len(rest) != want:
        form = "checkerboard:COLSxROWS:SQUARE" if kind == "checkerboard" else "charuco:COLSxROWS:SQUARE:MARKER:DICT"
        raise InputError(f"target {spec}: expected {form}")
    err = _Err(spec)
    if not re.fullmatch(r"\d+[xX]\d+", rest[0].strip()):
        raise err(f"size must be COLSxROWS, got {rest[0]!r}")
    nums = []
    for s in rest[1:3 if kind == "charuco" else 2]:
        try:
            nums.append(float(s))
        except ValueError:
            raise err(f"{s!r} is not a number (metres)") from None
    face = {"label": "board", "type": kind, "square": nums[0]}
    if kind == "checkerboard":
        face["corners"] = rest[0].strip()
    else:
        face.update(squares=rest[0].strip(), marker=nums[1], dictionary=rest[3].strip())
    return target_from_dict({"name": spec.strip(), "faces": [face]}, spec.strip())


def shipped_targets() -> list[str]:
    """Names of the targets shipped in calib/targets/."""
    return sorted(p.stem for p in TARGETS_DIR.glob("*.yaml"))


def load_target(name_or_path=DEFAULT_TARGET) -> Target:
    """A Target from a shipped name, a YAML path or an inline spec (see the module docstring)."""
    if isinstance(name_or_path, Target):
        return name_or_path
    s = str(name_or_path if name_or_path is not None else DEFAULT_TARGET).strip()
    if _INLINE.match(s):
        return parse_inline(s)
    path = Path(s)
    if not (path.suffix.lower() in (".yaml", ".yml") or path.exists()):
        shipped = TARGETS_DIR / f"{s}.yaml"
        if not shipped.exists():
            raise InputError(f"target {s}: no such file or shipped target (shipped: {', '.join(shipped_targets())}; "
                             "or checkerboard:COLSxROWS:SQUARE, charuco:COLSxROWS:SQUARE:MARKER:DICT)")
        path = shipped
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"target {path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"target {path}: invalid YAML{at}") from None
    return target_from_dict(d, str(path), name=path.stem)


# ---------------------------------------------------------------------------------- printing


def render_board_images(target: Target, dpi: float = 150) -> dict[str, np.ndarray]:
    """One uint8 grayscale image per board face (squares plus white margin) at its true size for
    `dpi` dots per inch. Points faces are skipped."""
    if not (isinstance(dpi, (int, float)) and dpi > 0):
        raise InputError(f"dpi must be positive, got {dpi!r}")
    import cv2

    out = {}
    px_per_m = dpi / 0.0254
    for f in target.faces:
        if f.kind == "points":
            continue
        sc, sr = f.n_squares
        pps = max(int(round(f.square * px_per_m)), 1)
        if f.kind == "charuco":
            # Draw at a resolution fine enough for the marker cells, then resample to the dpi.
            pat = f.pattern_image(max(pps, 64))
            if pat.shape[1] != sc * pps:
                pat = cv2.resize(pat, (sc * pps, sr * pps), interpolation=cv2.INTER_AREA)
        else:
            pat = f.pattern_image(pps)
        m = int(round(f.margin * px_per_m))
        img = np.full((pat.shape[0] + 2 * m, pat.shape[1] + 2 * m), 255, np.uint8)
        img[m:m + pat.shape[0], m:m + pat.shape[1]] = pat
        out[f.label] = img
    return out


def render_printable(target: Target, out_path, dpi: float = 150) -> Path:
    """Write one PNG with every board face side by side (labelled), atomically; returns the path."""
    import cv2

    imgs = render_board_images(target, dpi)
    if not imgs:
        raise InputError(f"target {target.name} has no printable board faces")
    gap = max(int(dpi * 0.4), 10)
    label_h = max(int(dpi * 0.3), 16)
    H = max(im.shape[0] for im in imgs.values()) + label_h + 2 * gap
    W = sum(im.shape[1] for im in imgs.values()) + gap * (len(imgs) + 1)
    sheet = np.full((H, W), 255, np.uint8)
    x = gap
    scale = label_h / 30.0
    for lab, im in imgs.items():
        sheet[gap + label_h:gap + label_h + im.shape[0], x:x + im.shape[1]] = im
        cv2.rectangle(sheet, (x - 1, gap + label_h - 1), (x + im.shape[1], gap + label_h + im.shape[0]), 160, 1)
        cv2.putText(sheet, f"{target.name}: {lab}", (x, gap + int(label_h * 0.8)), cv2.FONT_HERSHEY_SIMPLEX,
                    scale, 0, max(1, int(scale * 2)), cv2.LINE_AA)
        x += im.shape[1] + gap
    ok, buf = cv2.imencode(".png", sheet, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise OSError(f"cannot encode {out_path}")
    out_path = Path(out_path)
    atomic_write_bytes(out_path, buf.tobytes())
    return out_path
