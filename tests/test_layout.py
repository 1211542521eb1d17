"""The package layout: two import packages, imports that point one way, one home per concern."""
from __future__ import annotations

import ast
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Layers, lowest first. A module may import modules of a lower layer, or of its own subpackage.
LAYERS = {
    "calib": [["errors", "lazy"], ["camera", "optim"], ["io"], ["dlt", "targets"], ["detect", "sim"], ["calibrate"],
              ["image_calibration", "omnidir_baseline", "generic"]],
    "omnisfm": [["geometry"], ["io"], ["bundle"], ["measure"], ["sfm"], ["sim"], ["viz"], ["demo"], ["cli"]],
}


def _unit(module: str) -> tuple[str, str]:
    """(package, unit): the top-level package and its first-level subpackage or module."""
    parts = module.split(".")
    return parts[0], parts[1] if len(parts) > 1 else ""


def _layer(module: str) -> int:
    pkg, unit = _unit(module)
    if unit == "":
        return len(LAYERS[pkg])  # the package's own __init__ sits on top
    for k, units in enumerate(LAYERS[pkg]):
        if unit in units:
            return k
    raise AssertionError(f"{module}: not in any layer of {pkg} (add it to LAYERS)")


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) for every absolute import of calib or omnisfm, also inside
    functions; `from pkg import name` counts as importing pkg.name when that is a module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                is_module = (ROOT / Path(*sub.split("."))).with_suffix(".py").exists() or \
                    (ROOT / Path(*sub.split("."))).is_dir()
                out.append((node.lineno, sub if is_module else node.module))
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            out.append((node.lineno, "<relative>"))
    return [(n, m) for n, m in out if m == "<relative>" or m.split(".")[0] in ("calib", "omnisfm", "datasets")]


def _library_files():
    return sorted(p for pkg in ("calib", "omnisfm") for p in (ROOT / pkg).rglob("*.py"))


def test_imports_point_down_the_layers():
    bad = []
    for path in _library_files():
        me = _module_name(path)
        my_pkg, my_unit = _unit(me)
        for line, mod in _imports(path):
            where = f"{path.relative_to(ROOT)}:{line} imports {mod}"
            if mod == "<relative>":
                bad.append(f"{where} (use absolute imports)")
                continue
            pkg, unit = _unit(mod)
            if pkg == "datasets":
                bad.append(f"{where} (datasets is not an import package)")
            elif my_pkg == "calib" and pkg == "omnisfm":
                bad.append(f"{where} (calib never imports omnisfm)")
            elif pkg == my_pkg and unit != my_unit and my_unit and _layer(mod) >= _layer(me):
                bad.append(f"{where} (layer {_layer(mod)} from layer {_layer(me)})")
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_layer_table_covers_every_unit():
    for pkg in ("calib", "omnisfm"):
        units = {p.stem if p.is_file() else p.name for p in (ROOT / pkg).iterdir()
                 if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and (p / "__init__.py").exists())}
        known = {u for layer in LAYERS[pkg] for u in layer}
        assert units <= known, f"{pkg}: units without a layer: {sorted(units - known)}"


def test_every_package_names_its_public_api():
    missing = [str(p.relative_to(ROOT)) for p in _library_files() if p.name == "__init__.py"
               and "__all__" not in p.read_text(encoding="utf-8")]
    assert not missing, f"__init__ without __all__: {missing}"


def test_public_api_names_resolve():
    import importlib

    for p in _library_files():
        if p.name != "__init__.py":
            continue
        mod = importlib.import_module(_module_name(p))
        for name in mod.__all__:
            assert hasattr(mod, name), f"{mod.__name__}.__all__ names {name}, which it does not define"


def test_wheel_holds_only_calib_and_omnisfm(tmp_path):
    """Build the wheel from a copy of the sources (no dependencies, no network, nothing written
    into the checkout) and read its top-level import packages."""
    import shutil

    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    for name in ("calib", "omnisfm", "datasets"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(tmp_path), str(src)], capture_output=True, text=True)
    if r.returncode != 0 and "No module named" in r.stderr:
        pytest.skip(f"cannot build a wheel here: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    wheel = next(tmp_path.glob("omnisfm-*.whl"))
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
        dist_info = next(n for n in names if n.endswith(".dist-info/top_level.txt")) if any(
            n.endswith("top_level.txt") for n in names) else None
        if dist_info:
            assert set(z.read(dist_info).decode().split()) == {"calib", "omnisfm"}
    assert top == {"calib", "omnisfm"}, f"top-level entries of the wheel: {sorted(top)}"
    assert "calib/targets/data/corner-charuco.yaml" in names
