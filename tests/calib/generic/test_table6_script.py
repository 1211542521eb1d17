"""scripts/reproduce_seed001_table6.py: the cells that match the paper stay matched (seed 6, 80
rays, exact data), and each cell that differs is one the script explains."""
import importlib.util
import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def _load():
    spec = importlib.util.spec_from_file_location("table6", os.path.join(ROOT, "scripts", "reproduce_seed001_table6.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_table6_cells(capsys):
    mod = _load()
    import sys
    argv, sys.argv = sys.argv, ["reproduce_seed001_table6.py", "--samples", "80", "--seed", "6"]
    try:
        mod.main()
    finally:
        sys.argv = argv
    out = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line for line in out if line[:1].strip() and line.split()[0] in mod.PAPER}
    assert list(rows) == ["C-2D", "C-3D", "A-2D", "NC-2D", "NC-3D"]
    diffs = [line for line in out if line.startswith("  ") and ": ours " in line]
    assert len(diffs) == 5
    for line in diffs:
        alg, col = line.split()[0], line.split()[2].rstrip(":")
        assert (alg, col) in mod.WHY and "reason not known" not in line
    assert rows["NC-3D"].count("*") == 1 and "5/30 (19/30)" in rows["NC-3D"]
    assert rows["C-2D"].count("*") == 0
