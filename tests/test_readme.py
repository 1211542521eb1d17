"""The README's Python example runs as written, on rendered images of the default target."""
from __future__ import annotations

import itertools
import re
import shutil
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]


def _example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Python"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_example(tmp_path, monkeypatch, capsys):
    # four views of the default three-plane target through the demo's catadioptric camera (seed k
    # per view); the same images serve as board and scene images
    from calib.sim.render import render
    from calib.sim.three_planes import look_at
    from calib.targets.definitions import DEFAULT_TARGET, load_target
    from omnisfm import demo as D

    case = D.cases(quick=True)[0]
    target = load_target(DEFAULT_TARGET)
    (tmp_path / "board_images").mkdir()
    for k, c in enumerate(D.view_centres(4)):
        R, t = look_at(c, up=(0.0, 0.0, 1.0))
        img = render(case.camera, target, R, t, supersample=2, blur_sigma=0.6, noise_sigma=2.0,
                     mirror_radius=case.mirror_radius, blind_radius=case.blind_radius, seed=k)
        cv2.imwrite(str(tmp_path / "board_images" / f"view{k}.png"), img)
    shutil.copytree(tmp_path / "board_images", tmp_path / "scene_images")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(_example(), "README.md", "exec"), scope)
    out = scope["out"]
    assert out.success, out.message
    assert "registered 4 of 4 images" in capsys.readouterr().out
    assert (tmp_path / "recon" / "points.csv").exists()
    # the three faces are among the fitted planes: some triple of planes is mutually at right
    # angles within 3 sigma
    angles = {a.planes: a for a in out.measurements.angles}
    labels = sorted({p.label for p in out.measurements.planes})
    right = [tri for tri in itertools.combinations(labels, 3)
             if all(abs(angles[pair].deg - 90) < 3 * angles[pair].sigma_deg + 0.05 for pair in itertools.combinations(tri, 2))]
    assert right, [(a.planes, a.deg, a.sigma_deg) for a in out.measurements.angles]
