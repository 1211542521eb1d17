"""The command line's error contract: bad input is one line and exit status 2; anything else is
a bug, reported as such with exit status 1 (the traceback with --debug)."""
from __future__ import annotations

import pytest

from omnisfm import cli


def test_input_error_is_one_line_and_status_2(tmp_path, capsys):
    rc = cli.main(["reconstruct", "--calib", str(tmp_path / "missing.yaml"), "--tracks", str(tmp_path / "t.csv"),
                   "--out", str(tmp_path / "rec")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("omnisfm: error:") and "missing.yaml" in err[0]
    assert not (tmp_path / "rec").exists()


def test_internal_error_is_reported_as_a_bug_with_status_1(tmp_path, capsys, monkeypatch):
    from omnisfm.sfm import pipeline

    def broken(*args, **kwargs):
        raise ValueError("an internal invariant does not hold")

    monkeypatch.setattr(pipeline, "run", broken)
    from calib.io.calibration import camera_to_dict
    from calib.io.atomic import atomic_write_text
    import yaml
    from omnisfm.sim.scenes import default_camera

    atomic_write_text(tmp_path / "calib.yaml", yaml.safe_dump(camera_to_dict(default_camera())))
    (tmp_path / "t.csv").write_text("image,track,u,v\na,0,1,1\nb,0,2,2\n")
    args = ["reconstruct", "--calib", str(tmp_path / "calib.yaml"), "--tracks", str(tmp_path / "t.csv"),
            "--out", str(tmp_path / "rec")]
    rc = cli.main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and "internal error" in err[0] and "--debug" in err[0]
    assert not (tmp_path / "rec").exists()
    with pytest.raises(ValueError, match="internal invariant"):
        cli.main(["--debug"] + args)
