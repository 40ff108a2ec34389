"""The product's numbers pinned before the core's redesign (issue 26): every route's output on
fixed inputs, compared with ``tests/golden/*.npz`` to 1e-9 relative. A redesign that keeps the
behaviour passes this unchanged; one that changes a number must say why and regenerate:

    python tests/test_golden.py --update

Regenerated once since (issue 27): the weights out of merged nodes are softened (see
:mod:`pymeshlab_filters.engine.coarsen`), which moves the textured bunny's numbers (708 of its
5,051 vertices merge; R² by up to 3%, nearer its remesh's); the cloud, the sphere and the box
merge nothing that softens, and kept theirs to the bit.

And once more (issue 28): the sharp-feature labels are located on the two planes that meet at
a crease (:func:`pymeshlab_filters.engine.features.locate_creases`), one row of points
instead of a band about twice as wide. That alone moved only the cloud's ``mahf_feature``
(1,111 labels became 563), its copy ``feature`` and its ``lines``; every other case kept
its numbers. In the same round the point-cloud Laplacian's
neighbourhoods stopped crossing thin sheets (:func:`pymeshlab_filters.engine.cloud.
cloud_triangles`, given the cloud's normals): 13% of the cloud's points have a neighbour
passed over as off their sheet, which moves its R² by up to 22% of the peak (at a few
points); against the bunny mesh's own R² (``t = 10 h²``) the cloud's correlation went from
0.9655 to 0.9717 and the relative L2 from 0.178 to 0.155.

And once more (issue 30): the spectral bound's Lanczos iteration starts from a seeded vector
keyed by each node's smallest vertex rather than by the node's number
(:meth:`pymeshlab_filters.engine.coarsen.Aggregation.start_vector`), so that a partition of
the mesh on a cluster, whose nodes are numbered otherwise, finds the whole mesh's bound to
the bit. A mesh that merges nothing has the same start vector as before. Only the kernels
with merged nodes moved: the textured bunny's paper case and the cloud's, every attribute by
at most 3.8e-5 of its peak (the bound moves within Lanczos's tolerance, and the rows within
the kernel's accuracy); their labels and the other four cases kept their numbers.

And once more (issue 27): the paper variant's halo check weighs a row's value on its patch's
outer layer by the largest node mass next to it, and holds it to 3 times ``max(tol,
accuracy)`` of the peak instead of 4 (:func:`pymeshlab_filters.engine.spectral.held`): beside
the 1.34M scan's border, accepted rows were off by up to 8.4e-4 of their peak beyond their
patch (4.6e-4 now). A few rows are computed again over a larger halo: the sphere's 13
vertices moved by at most 1.5e-5 of R²'s peak, the cloud's attributes at about 100 points
by at most 2.7e-4 of their peak (the principal direction; R² 5.9e-6) and its feature
strength by 2.5e-6; the labels and the other four cases kept their numbers. The rest of
that round's changes (cheaper azimuths, scaling and recursion matrices) kept every number.

And once more (issue 30): the spectral bound is plain Lanczos's top Ritz value (three
vectors held, :func:`pymeshlab_filters.engine.expm.top_ritz_value`) instead of ARPACK's
restarted iteration (twenty), to the same tolerance (1e-3) and margin (2%): on a cluster's
client those vectors were the set-up's largest item. The bounds move within that tolerance
(the textured bunny's by 3e-8 relative, the 1.34M scan's by 1.8e-5), so the paper variant's
rows move within the kernel's accuracy: the textured bunny's paper case by at most 2.7e-5 of
an attribute's peak (the direction; R² 2.2e-6), the cloud's by 1.1e-5 (R² 8.4e-7), the
sphere's R² by 5.2e-7; the labels and the other three cases kept their numbers.

And once more (issue 28): a point whose 20 nearest neighbours do not fit two planes is
tried again on its 14 nearest (:func:`pymeshlab_filters.engine.location.locate_creases`;
faces narrower than 3 spacings). Only the cloud's labels moved: ``mahf_feature``, its copy
``feature`` and its ``lines`` (565 labels became 774, none dropped; the added ones a median
1.1 spacings from a label of before); every other number of every case is as it was.

And once more (issue 28): creases from 12° where their kink stands out of the noise, and a
third fit on the 10 nearest points, with a significant kink, for rims of plates under 3
spacings (:func:`pymeshlab_filters.engine.location.locate_creases`). Only the cloud's
``mahf_feature`` and its copy ``feature`` moved, by the third fit (774 labels became 811,
none dropped; the added ones a median 1.03 spacings from a label of before, at most 4.3);
its lines and every other number of every case are as they were.

The goldens are the numbers of an x86-64-v3 machine (AVX2). numpy and OpenBLAS pick other
kernels where the processor has AVX-512, which sum in other orders: on an AVX-512 Xeon the
sphere's responses moved by 4.2e-5 of their peak (numpy's kernels: the spectral bound's
Lanczos iteration stopped elsewhere within its tolerance) and one of the cloud's 5,051
feature labels flipped (OpenBLAS's), every other number the same to 1e-9. So the cases run
in a child process held to the AVX2 kernels (:data:`REFERENCE_KERNELS`), on any x86
machine; with them, that Xeon gives every golden number to 1e-9.

Cases (one worker, so that no sum's order depends on a pool), every attribute a filter writes
and the quality: the textured bunny through the pymeshlab filter (paper and Laguerre
variants, fusion of normals and luminance, two scales), MHW (fusion, two scales), the engine
on a sphere with an analytic signal, a point cloud of the bunny's vertices (both variants and
the sharp features), and the sharp-feature labels of a box mesh.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pymeshlab
import pytest

GOLDEN = Path(__file__).resolve().parent / "golden"
RTOL = 1e-9
# the kernels of an AVX2 machine, where the goldens were made: OpenBLAS's Haswell kernels,
# numpy's dispatch without AVX-512 (features the processor lacks are ignored)
REFERENCE_KERNELS = {
    "OPENBLAS_CORETYPE": "Haswell",
    "NPY_DISABLE_CPU_FEATURES": "AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL "
                                "AVX512_ICL AVX512_SPR X86_V4"}


def _bunny() -> pymeshlab.MeshSet:
    import pymeshlab_filters
    from pymeshlab_filters.samples import SAMPLES

    ms = pymeshlab_filters.load_mesh(SAMPLES / "bunny10k_textured.obj")
    pymeshlab_filters.preprocess(ms)
    return ms


def case_bunny_paper() -> dict[str, np.ndarray]:
    ms = _bunny()
    figures = ms.compute_scalar_by_mahf_per_vertex(signal="fusion", t=[5, 10], workers=1)
    return {name: ms.current_mesh().vertex_custom_scalar_attribute_array(name).copy()
            for name in figures["attributes"]} | {
        "quality": ms.current_mesh().vertex_scalar_array().copy()}


def case_bunny_laguerre() -> dict[str, np.ndarray]:
    ms = _bunny()
    figures = ms.compute_scalar_by_mahf_per_vertex(signal="normals", t=[10], k=2,
                                                   variant="laguerre", workers=1)
    return {name: ms.current_mesh().vertex_custom_scalar_attribute_array(name).copy()
            for name in figures["attributes"]} | {
        "quality": ms.current_mesh().vertex_scalar_array().copy()}


def case_bunny_mhw() -> dict[str, np.ndarray]:
    ms = _bunny()
    figures = ms.compute_scalar_by_mhw_per_vertex(signal="fusion", t=[5, 10])
    return {name: ms.current_mesh().vertex_custom_scalar_attribute_array(name).copy()
            for name in figures["attributes"]} | {
        "quality": ms.current_mesh().vertex_scalar_array().copy()}


def case_engine_sphere() -> dict[str, np.ndarray]:
    from conftest import sphere_mesh

    from pymeshlab_filters import engine

    vertices, faces = sphere_mesh(4)
    signal = vertices[:, 2] ** 2 + np.sin(3 * vertices[:, 0])
    r = engine.mahf(vertices, faces, vertices, signal, 0.01, k=1)
    return {"re": r.real.copy(), "im": r.imag.copy(), "r2": np.abs(r) ** 2}


def case_cloud() -> dict[str, np.ndarray]:
    ms = _bunny()
    mesh = ms.current_mesh()
    cloud = pymeshlab.MeshSet()
    cloud.add_mesh(pymeshlab.Mesh(mesh.vertex_matrix(),
                                  v_normals_matrix=mesh.vertex_normal_matrix()))
    run = cloud.compute_scalar_by_mahf_per_vertex(signal="normals", t=[10], workers=1)
    also = cloud.compute_scalar_by_mahf_per_vertex(signal="normals", t=[10], variant="laguerre",
                                                   prefix="lag", workers=1)
    figures = cloud.compute_selection_by_mahf_features_per_vertex(workers=1)
    mesh = cloud.current_mesh()
    names = run["attributes"] + also["attributes"] + figures["attributes"]
    return {name: mesh.vertex_custom_scalar_attribute_array(name).copy() for name in names} | {
        "feature": mesh.vertex_selection_array().astype(float),
        "lines": np.array([len(figures["lines"])], float)}


def case_box_features() -> dict[str, np.ndarray]:
    ms = pymeshlab.MeshSet()
    ms.create_cube(size=2.0)
    for _ in range(3):
        ms.meshing_surface_subdivision_midpoint(iterations=1,
                                                threshold=pymeshlab.PercentageValue(0))
    ms.compute_normal_per_vertex(weightmode="By Angle")
    figures = ms.compute_selection_by_mahf_features_per_vertex(workers=1)
    mesh = ms.current_mesh()
    return {"feature": mesh.vertex_selection_array().astype(float),
            "strength": mesh.vertex_custom_scalar_attribute_array(
                "mahf_feature_strength").copy(),
            "corners": np.array([figures["corners"]], float)}


CASES = {name[5:]: value for name, value in globals().items() if name.startswith("case_")}


def compute(folder: Path) -> None:
    """Every case's numbers, as ``folder/NAME.npz``, with :data:`REFERENCE_KERNELS` (this
    file run again as a child process when they are not this process's)."""
    if any(os.environ.get(name) != value for name, value in REFERENCE_KERNELS.items()):
        done = subprocess.run([sys.executable, __file__, "--compute", str(folder)],
                              env={**os.environ, **REFERENCE_KERNELS}, capture_output=True,
                              text=True, timeout=1200)
        assert done.returncode == 0, done.stderr[-3000:]
        return
    folder.mkdir(parents=True, exist_ok=True)
    for case, make in CASES.items():
        np.savez_compressed(folder / f"{case}.npz", **make())


@pytest.fixture(scope="module")
def computed(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("golden")
    compute(folder)
    return folder


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_numbers_are_the_pinned_ones(name, computed):
    path = GOLDEN / f"{name}.npz"
    assert path.is_file(), f"no golden file {path}: python tests/test_golden.py --update"
    pinned = np.load(path)
    got = np.load(computed / f"{name}.npz")
    assert sorted(got.files) == sorted(pinned.files)
    for key in pinned.files:
        expected = pinned[key]
        assert got[key].shape == expected.shape, key
        scale = max(float(np.abs(expected).max()), 1e-300)
        np.testing.assert_allclose(got[key], expected, rtol=RTOL, atol=RTOL * scale,
                                   err_msg=f"{name}: {key}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    if sys.argv[1:2] == ["--compute"]:
        compute(Path(sys.argv[2]))
    elif "--update" in sys.argv[1:]:
        compute(GOLDEN)
        print(*(GOLDEN / f"{case}.npz" for case in CASES), sep="\n")
    else:
        raise SystemExit("python tests/test_golden.py --update   # rewrites tests/golden/")
