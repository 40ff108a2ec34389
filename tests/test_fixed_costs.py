"""What a run pays before its work (issue 27): ``mahf --help`` and usage errors load no
numerical library, and ``import pymeshlab_filters`` binds the filters onto ``MeshSet`` whichever
is imported first, without importing them until they are used."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
import types

import pytest

HEAVY = ("numpy", "scipy", "pymeshlab", "matplotlib", "PIL", "pymeshlab_filters.engine")


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("argv, status", [(["--help"], 0), (["features", "--help"], 0),
                                          (["--k", "x"], 2), (["--t-unit", "km"], 2),
                                          (["--no-such-option"], 2)])
def test_help_and_usage_errors_load_no_numerical_library(argv, status):
    done = run_python(
        "import sys, json\n"
        "from pymeshlab_filters.cli import main\n"
        f"code = main({argv!r})\n"
        f"print(json.dumps([code, [m for m in {HEAVY!r} if m in sys.modules]]))\n")
    code, loaded = json.loads(done.stdout.strip().splitlines()[-1])
    assert (code, loaded) == (status, [])
    if status == 2:
        assert done.stderr.startswith("usage: mahf") or done.stderr.startswith("mahf: error")


def test_import_loads_neither_pymeshlab_nor_the_engine():
    done = run_python("import sys, pymeshlab_filters\n"
                      f"print([m for m in {HEAVY!r} if m in sys.modules])")
    assert done.stdout.strip() == "[]", done.stderr


@pytest.mark.parametrize("first", ["pymeshlab_filters", "pymeshlab"])
def test_the_filters_are_bound_whichever_is_imported_first(first):
    second = "pymeshlab" if first == "pymeshlab_filters" else "pymeshlab_filters"
    done = run_python(
        f"import {first}\nimport {second}\nimport inspect, json, sys\n"
        "import pymeshlab, pymeshlab_filters\n"
        "before = 'pymeshlab_filters.filters' in sys.modules\n"
        "ms = pymeshlab.MeshSet()\n"
        "ms.add_mesh(pymeshlab.Mesh([[0., 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.1]],\n"
        "                           [[0, 1, 2], [1, 3, 2]]))\n"
        "signature = str(inspect.signature(ms.compute_scalar_by_mahf_per_vertex))\n"
        "from pymeshlab_filters import filters\n"
        "bound = {name: getattr(pymeshlab.MeshSet, name) is getattr(filters, name)\n"
        "         for name in ('compute_scalar_by_mahf_per_vertex',\n"
        "                      'compute_scalar_by_mhw_per_vertex',\n"
        "                      'compute_selection_by_mahf_features_per_vertex')}\n"
        "print(json.dumps([before, signature, bound]))\n")
    before, signature, bound = json.loads(done.stdout.strip().splitlines()[-1])
    from pymeshlab_filters import filters

    assert before is False
    method = types.MethodType(filters.compute_scalar_by_mahf_per_vertex, object())
    assert signature == str(inspect.signature(method))
    assert bound == dict.fromkeys(bound, True) and len(bound) == 3


def test_the_public_names_are_the_modules_own():
    import pymeshlab_filters
    from pymeshlab_filters import cleaning, engine, filters, io, results

    assert pymeshlab_filters.preprocess is cleaning.preprocess
    assert pymeshlab_filters.engine is engine
    assert pymeshlab_filters.load_mesh is io.load_mesh
    assert pymeshlab_filters.save_result is results.save_result
    assert pymeshlab_filters.compute_scalar_by_mahf_per_vertex is \
        filters.compute_scalar_by_mahf_per_vertex
    assert set(pymeshlab_filters.__all__) <= set(dir(pymeshlab_filters))
    with pytest.raises(AttributeError, match="has no attribute 'nothing'"):
        pymeshlab_filters.nothing  # noqa: B018


@pytest.mark.parametrize("text, found", [(b"v 1 2 3\nMtlLib a.mtl\n", True),
                                         (b"v 1 2 3\nmtllib a.mtl\n", True),
                                         (b"v 1 2 3\nmtl lib a.mtl\n", False)])
def test_the_word_search_before_an_objs_lines_finds_it_across_chunks(text, found):
    """The case-blind search that spares reading an OBJ's lines for ``mtllib`` when none is
    there: found whatever its case, wherever the chunks are cut."""
    from pymeshlab_filters.io import _mentions

    for chunk in range(1, len(text) + 1):
        assert _mentions(text, b"mtllib", chunk) is found, chunk
