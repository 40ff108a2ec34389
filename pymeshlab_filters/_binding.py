"""The filters bound onto ``pymeshlab.MeshSet`` without importing them (nor pymeshlab) first.

Each filter is a descriptor on the class until it is first used, then the function itself:
``ms.compute_scalar_by_mahf_per_vertex(...)``,
``inspect.signature`` and ``help`` see the filter. Where pymeshlab is not imported yet, a
finder on ``sys.meta_path`` binds them as soon as it is (once, then it removes itself).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from types import ModuleType
from typing import Any

FILTERS = ("compute_scalar_by_mahf_per_vertex", "compute_scalar_by_mhw_per_vertex",
           "compute_selection_by_mahf_features_per_vertex")


class _Filter:
    """A ``MeshSet`` attribute that imports the filters when it is first looked up."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, instance: Any, owner: type | None = None) -> Any:
        import pymeshlab

        from . import filters

        for name in FILTERS:  # the functions replace these descriptors
            setattr(pymeshlab.MeshSet, name, getattr(filters, name))
        function = getattr(filters, self.name)
        return function if instance is None else function.__get__(instance, owner)


def bind(pymeshlab: ModuleType) -> None:
    """Put the lazy filters on ``pymeshlab.MeshSet`` (unless the real ones are there)."""
    for name in FILTERS:
        if not callable(pymeshlab.MeshSet.__dict__.get(name)):
            setattr(pymeshlab.MeshSet, name, _Filter(name))


class _AfterImport(importlib.abc.MetaPathFinder):
    """Finds nothing itself: tells pymeshlab's own loader to bind the filters after it has
    run the module."""

    def find_spec(self, name: str, path: Any, target: Any = None
                  ) -> importlib.machinery.ModuleSpec | None:
        if name != "pymeshlab":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)  # by the finders after this one
        if spec is None or spec.loader is None:
            return spec
        run = spec.loader.exec_module

        def exec_module(module: ModuleType) -> None:
            run(module)
            bind(module)

        spec.loader.exec_module = exec_module  # type: ignore[method-assign]
        return spec


def bind_when_imported(modules: dict[str, ModuleType]) -> None:
    """Bind now if pymeshlab is imported (``modules`` is ``sys.modules``), else when it is."""
    if "pymeshlab" in modules:
        bind(modules["pymeshlab"])
    elif not any(isinstance(finder, _AfterImport) for finder in sys.meta_path):
        sys.meta_path.insert(0, _AfterImport())
