"""Smoke test of scripts/generic_noise_table.py: every entry runs, is exact without noise and
has errors that grow with the noise (seed 0, 2 trials, 30 rays)."""
import importlib.util
import os

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def _load():
    spec = importlib.util.spec_from_file_location("generic_noise_table",
                                                  os.path.join(ROOT, "scripts", "generic_noise_table.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_noise_table_entries():
    mod = _load()
    assert all(callable(fn) and isinstance(name, str) for name, fn in mod.ENTRIES)
    rows = mod.run(mod.ENTRIES, (0.0, 1e-3), trials=2, n=30, seed=0)
    assert len(rows) == 2 * len(mod.ENTRIES)
    for (name, noise0, exact, f0), (_, noise1, noisy, f1) in zip(rows[0::2], rows[1::2]):
        assert f0 == 0, name
        assert np.radians(exact["ray_deg"]) < 1e-8 and exact["trans"] < 1e-8, name
        assert noisy["ray_deg_median"] > exact["ray_deg_median"], name
