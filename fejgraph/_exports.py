"""Lazy re-exports for a package's ``__init__``: its public names, each imported from its module on first use.

A package that re-exports names from heavy or optional modules (the simulators and studies, the rerun
viewer) lists them in ``__all__`` and resolves them through :func:`lazy_exports`, so that importing one
of its small modules does not import all of them.
"""
from __future__ import annotations

import importlib
import sys

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: dict[str, str]):
    """``(__getattr__, __dir__)`` for the package ``package`` re-exporting ``exports`` (public name ->
    module that defines it); a name is imported once, on first access, and then kept in the package."""

    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return __getattr__, __dir__
