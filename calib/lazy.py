"""Lazy public names for package ``__init__`` files (PEP 562): a package names its API without
importing every module (and their heavy dependencies) when one of them is imported."""
from __future__ import annotations

import importlib

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: dict[str, str]):
    """(``__all__``, ``__getattr__``, ``__dir__``) for a package whose public name N is the
    attribute N of the module ``exports[N]``, the attribute A for ``"module:A"``, or the module
    itself when ``exports[N]`` ends with ``.N``."""
    names = sorted(exports)

    def __getattr__(name: str):
        where = exports.get(name)
        if where is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, _, attr = where.partition(":")
        if not attr and module.rsplit(".", 1)[-1] == name:
            return importlib.import_module(module)
        return getattr(importlib.import_module(module), attr or name)

    def __dir__():
        return names

    return names, __getattr__, __dir__
