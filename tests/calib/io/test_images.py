"""Image folders (calib.io.images): one list of file types, natural order, .webp read everywhere
(detection, SfM image reading, `omnisfm calibrate --images`), bad folders."""
import cv2
import numpy as np
import pytest
import yaml

from calib.camera.sphere import SphereCamera
from calib.detect import detect_images
from calib.errors import InputError
from calib.io.images import IMAGE_SUFFIXES, list_images, natural_key, read_image
from calib.sim.render import render
from calib.sim.three_planes import look_at
from calib.targets.definitions import load_target
from omnisfm.cli import main
from omnisfm.sfm.features import read_image_folder

CAM = SphereCamera(width=500, height=500, xi=0.9, fx=150, fy=150, cx=251.5, cy=248.5)
CENTRES = ([1, 1, 1.1], [1.15, 0.95, 1], [0.9, 1.2, 1])


@pytest.fixture(scope="module")
def webp_folder(tmp_path_factory):
    """Three rendered views of the default target saved as (lossless) .webp, named so that
    lexicographic and natural order differ."""
    folder = tmp_path_factory.mktemp("webp")
    target = load_target("corner-charuco")
    for k, c in enumerate(CENTRES):
        R, t = look_at(0.45 * np.array(c, float) / np.linalg.norm(c))
        img = render(CAM, target, R, t, supersample=2, blur_sigma=0.5, noise_sigma=1.0,
                     mirror_radius=0.49 * CAM.width, blind_radius=0.05 * CAM.width, seed=20 + k)
        assert cv2.imwrite(str(folder / f"frame{(2, 10, 9)[k]}.webp"), img)
    return folder


def test_suffixes_are_the_union():
    assert set(IMAGE_SUFFIXES) == {".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".pnm", ".bmp", ".tif", ".tiff", ".webp"}


def test_natural_order_and_mixed_case_suffixes(tmp_path):
    assert natural_key("frame2") < natural_key("frame10") < natural_key("frame100")
    assert sorted(["frame10.png", "Frame2.png", "frame1.png"], key=natural_key) == ["frame1.png", "Frame2.png", "frame10.png"]
    assert sorted(["a1", "a01"], key=natural_key) == sorted(["a01", "a1"], key=natural_key)  # total order
    img = np.zeros((8, 8), np.uint8)
    for name in ("frame10.PNG", "frame2.Jpg", "frame1.png", "frame3.WEBP", "frame11.TIFF"):
        assert cv2.imwrite(str(tmp_path / name.lower()), img)
        (tmp_path / name.lower()).rename(tmp_path / name)
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "sub.png").mkdir()  # a folder is not an image
    assert [p.name for p in list_images(tmp_path)] == ["frame1.png", "frame2.Jpg", "frame3.WEBP", "frame10.PNG",
                                                       "frame11.TIFF"]
    assert [p.name for p in list_images(str(tmp_path))] == [p.name for p in list_images(tmp_path)]
    # Given paths keep the given order.
    paths = [tmp_path / "frame10.PNG", tmp_path / "frame1.png"]
    assert list_images(paths) == paths
    assert read_image(tmp_path / "frame3.WEBP", gray=True).shape == (8, 8)
    assert read_image(tmp_path / "frame3.WEBP", gray=False).shape == (8, 8, 3)


def test_webp_folder_is_read_by_detection_and_sfm(webp_folder):
    corr, report = detect_images(webp_folder)
    assert [d.name for d in report.images] == ["frame2.webp", "frame9.webp", "frame10.webp"]
    assert report.n_usable == 3 and all(d.n_corners > 60 for d in report.images), str(report)
    images = read_image_folder(webp_folder)
    assert list(images) == ["frame2.webp", "frame9.webp", "frame10.webp"]
    assert all(im.shape == (500, 500, 3) and im.dtype == np.uint8 for im in images.values())


def test_calibrate_images_on_webp_end_to_end(webp_folder, tmp_path, capsys):
    out = tmp_path / "calib.yaml"
    assert main(["calibrate", "--images", str(webp_folder), "--out", str(out)]) == 0, capsys.readouterr().err
    d = yaml.safe_load(out.read_text())
    assert set(d["images"]) == {"frame2.webp", "frame9.webp", "frame10.webp"}
    assert d["image_width"] == 500 and d["image_height"] == 500
    assert abs(d["fx"] - CAM.fx) < 0.05 * CAM.fx and abs(d["cx"] - CAM.cx) < 3 and d["rms_px"] < 0.5


def test_bad_folders(tmp_path):
    with pytest.raises(InputError, match="no such image or folder") as e:
        list_images(tmp_path / "missing")
    assert "\n" not in str(e.value)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="no images") as e:
        list_images(tmp_path)
    assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="no images"):
        read_image_folder(tmp_path)
    with pytest.raises(InputError, match="no images"):
        detect_images(tmp_path)
    with pytest.raises(InputError, match="does not exist"):
        read_image_folder(tmp_path / "missing")
    with pytest.raises(InputError, match="no images given"):
        list_images([])
    (tmp_path / "bad.webp").write_bytes(b"not an image")
    with pytest.raises(InputError, match="cannot read image"):
        read_image(tmp_path / "bad.webp", gray=True)
    with pytest.raises(InputError, match="cannot read image"):
        read_image_folder(tmp_path)
