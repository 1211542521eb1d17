"""The data-set manifests of datasets/ and their loader."""
from __future__ import annotations

import importlib

import pytest

from calib.errors import InputError
from calib.io import manifest
from calib.targets.definitions import load_target

IMAGE_SUFFIXES = (".jpg", ".png", ".pgm")


def test_every_real_set_is_described():
    sets = manifest.real_sets()
    assert {"mei_para", "ocamcalib_miniomni", "urban_fisheye2", "opencv_fisheye_stereo_JY"} <= set(sets)
    for s in sets.values():
        assert s.camera_kind in ("catadioptric", "fisheye")
        assert s.licence and s.source and s.good_for
        load_target(s.board)  # the board spec parses


def test_real_sets_match_their_folders():
    root = manifest.data_root()
    if not root.is_dir():
        pytest.skip(f"no data root at {root}")
    for s in manifest.real_sets().values():
        folder = s.path()
        assert folder.is_dir(), f"{s.name}: {folder} missing"
        subs = [folder / d for d in s.subfolders] or [folder]
        n = sum(1 for d in subs for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        assert n == s.n_images, f"{s.name}: {n} images, the manifest says {s.n_images}"


def test_synthetic_builders_exist():
    scenes = manifest.synthetic_scenes()
    assert scenes
    for sc in scenes.values():
        module, _, name = sc.builder.rpartition(".")
        assert callable(getattr(importlib.import_module(module), name)), sc.builder


def test_unknown_set_is_an_input_error():
    with pytest.raises(InputError, match="no data set named"):
        manifest.real_set("nope")
