"""The one-command demo in its reduced setting, end to end, with its accuracy table checked."""
import yaml

from omnisfm.cli import main
from omnisfm.viz.log import read_entities


def test_demo_quick(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--quick"]) == 0
    out = capsys.readouterr().out
    assert "catadioptric" in out and "fisheye" in out
    table = yaml.safe_load((tmp_path / "demo_table.yaml").read_text())
    for case, rows in table.items():
        r = {row["quantity"]: row for row in rows}
        assert abs(r["xi"]["estimate"] - r["xi"]["truth"]) < 0.03, case
        for n in ("fx", "fy"):
            assert abs(r[n]["estimate"] / r[n]["truth"] - 1) < 0.02, (case, n)
        for n in ("cx", "cy"):
            assert abs(r[n]["estimate"] - r[n]["truth"]) < 1.0, (case, n)
        assert 0.05 < r["calibration RMS px"]["estimate"] < 0.6, case
        angles = [v for k, v in r.items() if k.startswith("angle")]
        assert len(angles) == 3 and all(abs(a["estimate"] - 90) < 0.5 for a in angles), case
        assert 0.05 < r["mean point error mm"]["estimate"] < 2.0, case
        assert (tmp_path / case / "calib.yaml").exists() and (tmp_path / case / "recon" / "points.csv").exists()
    ents = read_entities(tmp_path / "demo.rrd")
    for case in ("catadioptric", "fisheye"):
        assert f"/{case}/world/target/points" in ents
        assert sum(e.startswith(f"/{case}/world/cameras/") for e in ents) >= 3
        assert sum(e.startswith(f"/{case}/images/") and e.endswith("/image") for e in ents) >= 3
        assert {f"/{case}/world/planes/x0", f"/{case}/world/planes/y0", f"/{case}/world/planes/z0"} <= set(ents)
    assert not list(tmp_path.glob("tmp*"))  # the rendered-image scratch folder is gone
