"""Target definitions: shipped targets, inline specs, file errors, printing."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.errors import InputError
from calib.targets.definitions import DEFAULT_TARGET, load_target, render_board_images, render_printable, shipped_targets


def test_shipped_targets_load():
    names = shipped_targets()
    assert {"corner-charuco", "corner-checkerboard"} <= set(names)
    assert DEFAULT_TARGET == "corner-charuco"
    for name in names:
        t = load_target(name)
        assert t.name == name
        ids = t.ids
        assert len(set(ids.tolist())) == len(ids) == len(t.points) == len(t.labels)
        assert np.all(np.isfinite(t.points))


@pytest.mark.parametrize("name", ["corner-charuco", "corner-checkerboard"])
def test_corner_targets_geometry(name):
    t = load_target(name)
    assert [f.label for f in t.faces] == ["x0", "y0", "z0"]
    for axis, f in enumerate(t.faces):
        P = f.corners_target
        assert np.allclose(P[:, axis], 0.0)  # the face lies in its plane
        assert P.min() >= 0 and P.max() <= 0.5
        # The board is seen from the positive octant: its front normal (-z of the face) is +axis.
        assert np.allclose(-f.R_target_from_face[:, 2], np.eye(3)[axis])
        # The sheet stays inside [0, 0.5]^2 of its plane.
        x0, x1, y0, y1 = f.extent
        sheet = np.array([[x, y, 0.0] for x in (x0, x1) for y in (y0, y1)])
        S = sheet @ f.R_target_from_face.T + f.t_target_from_face
        assert S.min() >= -1e-9 and S.max() <= 0.5 + 1e-9
    if name == "corner-charuco":
        mids = np.concatenate([f.marker_ids for f in t.faces])
        assert len(set(mids.tolist())) == len(mids) == 120
        assert len(t.ids) == 192
    else:
        assert [f.corner_grid for f in t.faces] == [(9, 8), (8, 7), (7, 6)]


def test_default_target():
    assert load_target().name == "corner-charuco"
    assert load_target(None).name == "corner-charuco"


def test_inline_checkerboard():
    t = load_target("checkerboard:8x6:0.0244")
    assert len(t.ids) == 48 and t.faces[0].label == "board"
    P = t.points
    assert np.allclose(P[0], [0.0244, 0.0244, 0])
    assert np.allclose(P[1], [2 * 0.0244, 0.0244, 0])  # row-major, cols first
    assert np.allclose(P[47], [8 * 0.0244, 6 * 0.0244, 0])
    pts, labels = t.lookup([0, 47])
    assert np.allclose(pts[1], P[47]) and list(labels) == ["board", "board"]


def test_inline_charuco_matches_opencv():
    t = load_target("charuco:7x5:0.04:0.03:DICT_5X5_100")
    f = t.faces[0]
    assert len(t.ids) == 24 and len(f.marker_ids) == 17
    board = f.charuco_board()
    assert np.allclose(np.asarray(board.getChessboardCorners()), f.corners_face)


@pytest.mark.parametrize("spec", ["checkerboard:8x6", "checkerboard:8-6:0.02", "checkerboard:8x6:abc",
                                  "checkerboard:1x6:0.02", "charuco:7x5:0.04:0.05:DICT_5X5_100",
                                  "charuco:7x5:0.04:0.03:DICT_NOPE", "charuco:7x5:0.04:0.03",
                                  "charuco:40x40:0.04:0.03:DICT_4X4_50", "no-such-target"])
def test_inline_errors(spec):
    with pytest.raises(InputError) as e:
        load_target(spec)
    assert "\n" not in str(e.value) and spec.split(":")[0] in str(e.value)


def test_points_target(tmp_path):
    p = tmp_path / "survey.yaml"
    p.write_text("faces:\n  - label: wall\n    type: points\n    points:\n      - [10, 0, 0, 0]\n"
                 "      - [11, 1.0, 0, 0.5]\n    target_from_face: {rvec: [0, 0, 1.5707963267948966], t: [1, 2, 3]}\n")
    t = load_target(p)
    assert t.name == "survey" and list(t.ids) == [10, 11]
    assert np.allclose(t.points, [[1, 2, 3], [1, 3, 3.5]])


BAD = {
    "missing_faces": ("name: x\n", "missing key 'faces'"),
    "empty_faces": ("faces: []\n", "non-empty list"),
    "missing_square": ("faces:\n  - {label: a, type: checkerboard, corners: [4, 3]}\n", "missing key 'square'"),
    "bad_type": ("faces:\n  - {label: a, type: circles, corners: [4, 3], square: 0.1}\n", "'type' must be"),
    "wrong_value_type": ("faces:\n  - {label: a, type: checkerboard, corners: [4, 3], square: big}\n",
                         "square must be a number"),
    "float_corners": ("faces:\n  - {label: a, type: checkerboard, corners: [4.5, 3], square: 0.1}\n",
                      "must be an integer"),
    "unknown_dict": ("faces:\n  - {label: a, type: charuco, squares: [4, 3], square: 0.1, marker: 0.07, "
                     "dictionary: DICT_9X9_1}\n", "unknown ArUco dictionary"),
    "marker_overlap": ("faces:\n  - {label: a, type: charuco, squares: [4, 4], square: 0.1, marker: 0.07, "
                       "dictionary: DICT_4X4_50}\n  - {label: b, type: charuco, squares: [4, 4], square: 0.1, "
                       "marker: 0.07, dictionary: DICT_4X4_50, first_marker_id: 4}\n", "marker id 4"),
    "corner_overlap": ("faces:\n  - {label: a, type: checkerboard, corners: [4, 3], square: 0.1}\n"
                       "  - {label: b, type: checkerboard, corners: [4, 3], square: 0.1, first_corner_id: 5}\n",
                       "corner id 5"),
    "point_id_overlap": ("faces:\n  - {label: a, type: checkerboard, corners: [4, 3], square: 0.1}\n"
                         "  - {label: b, type: points, points: [[3, 0, 0, 0]]}\n", "corner id 3"),
    "duplicate_label": ("faces:\n  - {label: a, type: checkerboard, corners: [4, 3], square: 0.1}\n"
                        "  - {label: a, type: checkerboard, corners: [5, 3], square: 0.1}\n", "more than once"),
    "not_rotation": ("faces:\n  - {label: a, type: checkerboard, corners: [4, 3], square: 0.1, "
                     "target_from_face: {R: [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}}\n", "not a rotation"),
    "unknown_key": ("faces:\n  - {label: a, type: checkerboard, corners: [4, 3], square: 0.1, colour: red}\n",
                    "unknown key(s) colour"),
    "invalid_yaml": ("faces: [\n", "invalid YAML"),
    "not_mapping": ("- 1\n- 2\n", "mapping"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_target_file_errors(tmp_path, case):
    text, expected = BAD[case]
    p = tmp_path / f"{case}.yaml"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        load_target(str(p))
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and expected in msg, msg


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="nope.yaml"):
        load_target(tmp_path / "nope.yaml")


def test_render_board_images_and_printable(tmp_path):
    t = load_target("corner-charuco")
    imgs = render_board_images(t, dpi=30)
    assert set(imgs) == {"x0", "y0", "z0"}
    px_per_m = 30 / 0.0254
    for lab, im in imgs.items():
        assert im.dtype == np.uint8 and im.ndim == 2
        assert abs(im.shape[1] - 0.5 * px_per_m) <= 3  # the 0.5 m sheet at 30 dpi
    # The printed ChArUco is detectable by OpenCV with the face's board.
    big = render_board_images(t, dpi=100)["y0"]
    cc, cid, _, _ = cv2.aruco.CharucoDetector(t.face("y0").charuco_board()).detectBoard(big)
    assert cid is not None and len(cid) == 64
    out = render_printable(t, tmp_path / "sub" / "corner.png", dpi=30)
    sheet = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert sheet is not None and sheet.shape[1] > 3 * imgs["x0"].shape[1]
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".tmp")]
    cb = render_board_images(load_target("checkerboard:5x4:0.02"), dpi=25.4)["board"]
    assert cb.shape == (5 * 20 + 40, 6 * 20 + 40) and cb[20, 20] == 0 and cb[20, 40] == 255
