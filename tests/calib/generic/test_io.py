"""calib.generic.io: the sample,view,X,Y,Z correspondence file (seeded synthetic data)."""
import numpy as np
import pytest

from calib.errors import InputError
from calib.generic.io import parse_correspondences, read_correspondences, write_correspondences


def _text(rows, header="sample,view,X,Y,Z"):
    return header + "\n" + "\n".join(rows) + "\n"


def test_round_trip_exact(tmp_path):
    rng = np.random.default_rng(3)
    P = rng.normal(size=(7, 3, 3))
    px = rng.uniform(0, 100, (7, 2))
    f = tmp_path / "c.csv"
    write_correspondences(f, P, samples=np.arange(10, 17), pixels=px)
    c = read_correspondences(f)
    assert np.array_equal(c.points, P) and np.array_equal(c.pixels, px)
    assert c.samples.tolist() == list(range(10, 17)) and c.views.tolist() == [0, 1, 2]
    assert c.has_pixels and not c.planar


def test_planar_and_default_pixels(tmp_path):
    P = np.random.default_rng(4).normal(size=(5, 3, 3))
    P[:, :, 2] = 0.0
    f = tmp_path / "p.csv"
    write_correspondences(f, P)
    c = read_correspondences(f)
    assert c.planar and not c.has_pixels
    assert c.pixels[:, 0].tolist() == [0, 1, 2, 3, 4] and np.all(c.pixels[:, 1] == 0)


@pytest.mark.parametrize("rows, message", [
    (["0,0,1,2,3", "0,1,1,2,3", "1,0,1,2,3", "1,1,1,2,3"], "need at least 3"),
    (["0,0,1,2,3", "0,1,1,2,3", "0,2,1,2,3", "1,0,1,2,3"], "seen in one view only"),
    (["0,0,1,2,3", "0,1,1,2,3", "0,2,1,2,3", "1,0,1,2,3", "1,1,1,2,3"], "misses view"),
    (["0,0,nan,2,3", "0,1,1,2,3", "0,2,1,2,3"], "not a finite number"),
    (["0,0,x,2,3", "0,1,1,2,3", "0,2,1,2,3"], "not a number"),
    (["0,0,1,2,0", "0,1,1,2,3", "0,2,1,2,0", "1,0,1,2,0", "1,1,1,2,3", "1,2,1,2,0"], "mixed planar"),
    (["0,0,1,2,3", "0,0,1,2,3", "0,1,1,2,3", "0,2,1,2,3"], "view 0 twice"),
])
def test_bad_input_one_line(rows, message):
    with pytest.raises(InputError, match=message) as e:
        parse_correspondences(_text(rows))
    assert "\n" not in str(e.value)


def test_bad_header_and_missing_file(tmp_path):
    with pytest.raises(InputError, match="bad header"):
        parse_correspondences(_text(["0,0,1,2"], "sample,view,X,Y"))
    with pytest.raises(InputError, match="cannot read"):
        read_correspondences(tmp_path / "absent.csv")


def test_writer_atomic_on_bad_points(tmp_path):
    f = tmp_path / "c.csv"
    with pytest.raises(InputError):
        write_correspondences(f, np.full((2, 3, 3), np.nan))
    assert not f.exists() and not list(tmp_path.iterdir())
