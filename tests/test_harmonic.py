"""MAHF, its Laguerre–Gauss variant and MHW: analytic cases, invariants, a slow oracle."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import grid_mesh, sphere_mesh

from pymeshlab_filters import engine
from pymeshlab_filters.engine import MahfSolver, laguerre, squared_modulus


def rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.fixture(scope="module")
def plane():
    vertices, faces = grid_mesh(61)
    x, y = vertices[:, 0], vertices[:, 1]
    image = np.sin(0.35 * x + 0.2 * y) + (x > 30) + np.exp(-((x - 20) ** 2 + (y - 30) ** 2) / 20)
    normals = np.tile([0.0, 0.0, 1.0], (len(vertices), 1))
    return vertices, faces, normals, image


def direct_chf(vertices, mass, image, rows, t, k, laguerre=False):
    """Circular harmonic filter of image processing by a direct 2-D sum: Gaussian radial
    profile of variance 2t per axis (times (rho / sigma)^k, sigma = sqrt(2t), for
    Laguerre–Gauss), weights = vertex areas."""
    d = vertices[None, :, :2] - vertices[rows, None, :2]
    gauss = np.exp(-(d**2).sum(-1) / (4 * t)) / (4 * np.pi * t) * mass[None, :]
    z = d[..., 0] + 1j * d[..., 1]
    if laguerre:
        harmonic = (z / np.sqrt(2 * t))**k
    else:
        harmonic = np.exp(1j * k * np.angle(z))
        if k:
            harmonic[np.arange(len(rows)), rows] = 0
    return (gauss * harmonic) @ image


def interior(vertices: np.ndarray, margin: float) -> np.ndarray:
    lo, hi = vertices[:, :2].min(0) + margin, vertices[:, :2].max(0) - margin
    return np.flatnonzero(np.all((vertices[:, :2] > lo) & (vertices[:, :2] < hi), axis=1))


@pytest.mark.parametrize(("k", "variant"), [(0, "paper"), (1, "paper"), (2, "paper"),
                                            (3, "paper"), (4, "paper"), (1, "laguerre"),
                                            (2, "laguerre")])
def test_plane_equals_the_image_filter(plane, k, variant):
    """Paper variant: the circular harmonic filter with a Gaussian profile of variance 2t;
    Laguerre variant: the Laguerre–Gauss one ((rho / sigma)^k times the Gaussian). Direct 2-D
    sums."""
    vertices, faces, normals, image = plane
    t = 5.0
    _, mass = engine.laplacian(vertices, faces)
    rows = interior(vertices, (7 if variant == "paper" else 8) * np.sqrt(t))
    r = engine.mahf(vertices, faces, normals, image, t, k=k, variant=variant)
    expected = direct_chf(vertices, mass, image, rows, t, k, laguerre=variant == "laguerre")
    assert np.abs(r[rows] - expected).max() <= 0.02 * np.abs(expected).max()


@pytest.fixture(scope="module")
def bumpy():
    """A sphere with bumps (no symmetry), its normals and a two-level signal."""
    vertices, faces = sphere_mesh(3)
    radius = 1 + 0.08 * np.sin(3 * vertices[:, 0]) * np.cos(2 * vertices[:, 1])
    vertices = vertices * radius[:, None]
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertices, faces))
    ms.compute_normal_per_vertex(weightmode="By Angle")
    normals = ms.current_mesh().vertex_normal_matrix().copy()
    signal = (vertices[:, 0] + 0.3 * vertices[:, 2] > 0.1).astype(float)
    return vertices, faces, normals, signal


def test_frame_choice_changes_nothing(bumpy, rng):
    vertices, faces, normals, signal = bumpy
    frames = rng.normal(size=vertices.shape)
    for k in (1, 2, 3):
        a = MahfSolver(vertices, faces, normals, method="exact")
        b = MahfSolver(vertices, faces, normals, method="exact", frames=frames)
        ra, rb = a.response(signal, 0.01, k=k), b.response(signal, 0.01, k=k)
        np.testing.assert_allclose(np.abs(rb), np.abs(ra), rtol=1e-9, atol=1e-12)
        da = engine.direction(ra, a.e1, a.e2, k)
        db = engine.direction(rb, b.e1, b.e2, k)
        # one of the k symmetric directions: the angle between them is a multiple of 2π/k
        cross = np.einsum("ij,ij->i", np.cross(da, db), a.normals)
        angle = np.arctan2(cross, np.einsum("ij,ij->i", da, db)) * k / (2 * np.pi)
        np.testing.assert_allclose(angle, np.round(angle), atol=1e-6)
        if k == 1:
            np.testing.assert_allclose(db, da, atol=1e-8)
    assert not np.allclose(a.e1, b.e1)


def test_rigid_motion_and_scaling_change_nothing(bumpy, rng):
    vertices, faces, normals, signal = bumpy
    rot, shift, scale = rotation(rng), rng.normal(size=3), 3.7
    moved = (vertices @ rot.T) * scale + shift
    t = 0.02
    for k in (0, 1, 3):
        before = np.abs(engine.mahf(vertices, faces, normals, signal, t, k=k, method="exact"))
        after = np.abs(engine.mahf(moved, faces, normals @ rot.T, signal, t * scale**2, k=k,
                                   method="exact"))
        np.testing.assert_allclose(after, before, rtol=1e-8, atol=1e-12)
    # the fast path: the patches differ after the motion, the result within its accuracy
    sphere_v, sphere_f = sphere_mesh(4)
    n = sphere_v / np.linalg.norm(sphere_v, axis=1, keepdims=True)
    s = np.sin(4 * sphere_v[:, 0]) + sphere_v[:, 1] ** 2
    h2 = engine.mean_edge_length(sphere_v, sphere_f) ** 2
    a = np.abs(engine.mahf(sphere_v, sphere_f, n, s, 10 * h2, k=1))
    b = np.abs(engine.mahf(sphere_v @ rot.T * scale + shift, sphere_f, n @ rot.T, s,
                           10 * h2 * scale**2, k=1))
    assert np.abs(a - b).max() < 1e-3 * a.max()


def test_order_zero_is_heat_smoothing(bumpy):
    vertices, faces, normals, signal = bumpy
    H = engine.heat_operator(vertices, faces, 0.03, method="exact")
    r = engine.mahf(vertices, faces, normals, signal, 0.03, k=0, method="exact")
    np.testing.assert_allclose(r.real, H @ signal, atol=1e-12)
    assert np.abs(r.imag).max() == 0


def slow_mahf(vertices, faces, normals, signal, t, k):
    """The definition, pair by pair: r_i = sum_j H[i, j] exp(i k theta_ij) s_j (j != i for k > 0),
    with the exact heat operator."""
    H = engine.heat_operator(vertices, faces, t, method="exact").tocoo()
    theta = engine.azimuths(vertices, normals, H.row, H.col)
    out = np.zeros(len(vertices), complex)
    for i, j, h, angle in zip(H.row, H.col, H.data, theta, strict=True):
        if k == 0 or i != j:
            out[i] += h * np.exp(1j * k * angle) * signal[j]
    return out


@pytest.mark.parametrize("k", [1, 2])
def test_fast_path_matches_slow_oracle(k):
    vertices, faces = sphere_mesh(4)
    normals = vertices.copy()
    signal = np.cos(3 * vertices[:, 0]) + (vertices[:, 2] > 0.3)
    t = 8 * engine.mean_edge_length(vertices, faces) ** 2
    fast = engine.mahf(vertices, faces, normals, signal, t, k=k, method="chebyshev")
    slow = slow_mahf(vertices, faces, normals, signal, t, k)
    assert np.abs(fast - slow).max() < 1e-3 * np.abs(slow).max()


def test_channels_add_up_and_solver_serves_many(bumpy):
    vertices, faces, normals, signal = bumpy
    solver = MahfSolver(vertices, faces, normals, method="exact")
    out = solver.responses({"n": normals, "s": signal}, t=[0.01, 0.03], k=[1, 2])
    assert set(out) == {(name, t, k) for name in "ns" for t in (0.01, 0.03) for k in (1, 2)}
    r = out["n", 0.03, 2]
    assert r.shape == (len(vertices), 3)
    per_channel = [engine.mahf(vertices, faces, normals, normals[:, c], 0.03, k=2,
                               method="exact") for c in range(3)]
    np.testing.assert_allclose(squared_modulus(r), sum(np.abs(p) ** 2 for p in per_channel),
                               rtol=1e-10)
    np.testing.assert_allclose(out["s", 0.01, 1], solver.response(signal, 0.01, k=1),
                               rtol=1e-12, atol=1e-15)


def test_laguerre_matches_explicit_operator(bumpy):
    vertices, faces, normals, signal = bumpy
    t = 0.02
    H = engine.HeatKernel(vertices, faces, tol=0.0).operator(t, method="exact").tocoo()
    solver = MahfSolver(vertices, faces, normals)
    offsets = np.array([complex(*(vertices[j] - vertices[i]) @ np.c_[solver.e1[i], solver.e2[i]])
                        for i, j in zip(H.row, H.col, strict=True)])
    for k in range(1, 9):
        # the profile (rho / sigma)^k, sigma = sqrt(2 t): no length unit
        terms = H.data * (offsets / np.sqrt(2 * t))**k * signal[H.col]
        explicit = np.bincount(H.row, terms.real, len(vertices)) + 1j * np.bincount(
            H.row, terms.imag, len(vertices))
        fast = solver.response(signal, t, k=k, variant="laguerre")
        assert np.abs(fast - explicit).max() <= 1e-6 * np.abs(explicit).max()


def test_mhw_of_first_harmonic_on_sphere():
    vertices, faces = sphere_mesh(5, radius=2.0)
    z = vertices[:, 2]
    lam = 2 / 2.0**2
    for t in (0.1, 1.0):
        w = engine.mhw(vertices, faces, z, t)
        np.testing.assert_allclose(w, t * lam * np.exp(-t * lam) * z, atol=2e-3 * t * lam)


def test_bad_input_is_named(bumpy):
    vertices, faces, normals, signal = bumpy
    with pytest.raises(ValueError, match=r"k must be an integer in \[0, 8\], got 9"):
        engine.mahf(vertices, faces, normals, signal, 0.01, k=9)
    with pytest.raises(ValueError, match="k must be an integer"):
        engine.mahf(vertices, faces, normals, signal, 0.01, k=1.5)
    with pytest.raises(ValueError, match="variant must be one of paper, laguerre; got 'x'"):
        engine.mahf(vertices, faces, normals, signal, 0.01, variant="x")
    with pytest.raises(ValueError, match=rf"signal must have shape \({len(vertices)},\) or"):
        engine.mahf(vertices, faces, normals, signal[:-1], 0.01)
    with pytest.raises(ValueError, match="signal contains NaN or infinite values"):
        engine.mahf(vertices, faces, normals, signal * np.nan, 0.01)
    zero = normals.copy()
    zero[5] = 0
    with pytest.raises(ValueError, match=r"1 normals have zero length \(first: vertex 5\)"):
        engine.mahf(vertices, faces, zero, signal, 0.01)
    with pytest.raises(ValueError, match=rf"normals must have shape \({len(vertices)}, 3\)"):
        engine.mahf(vertices, faces, normals[:, :2], signal, 0.01)
    with pytest.raises(ValueError, match=rf"frames must have shape \({len(vertices)}, 3\)"):
        engine.mahf(vertices, faces, normals, signal, 0.01, frames=normals[:3])
    with pytest.raises(ValueError, match=r"t must be positive and finite, got \[-1.0\]"):
        engine.mahf(vertices, faces, normals, signal, -1.0)


@pytest.mark.parametrize("variant", ["paper", "laguerre"])
def test_centered_filter_ignores_constants_and_equals_the_definition(bumpy, variant):
    vertices, faces, normals, signal = bumpy
    solver = MahfSolver(vertices, faces, normals, method="exact")
    t = 0.02
    leak = solver.response(np.ones(len(vertices)), t, k=1, variant=variant)
    assert np.abs(leak).max() > 1e-3          # the paper's filter sees a constant a little
    flat = solver.response(np.full(len(vertices), 3.0), t, k=1, variant=variant, centered=True)
    assert np.abs(flat).max() < 1e-12
    H = engine.heat_operator(vertices, faces, t, method="exact").toarray()
    plain = solver.response(signal, t, k=2, variant=variant)
    centered = solver.response(signal, t, k=2, variant=variant, centered=True)
    # r_i(s - s_i) = r_i(s) - s_i r_i(1)
    np.testing.assert_allclose(centered, plain - signal * solver.response(
        np.ones(len(vertices)), t, k=2, variant=variant), atol=1e-12)
    np.testing.assert_allclose(solver.response(signal, t, k=0, centered=True).real,
                               H @ signal, atol=1e-12)


def test_laguerre_is_invariant_to_frames_motion_and_scale(bumpy, rng):
    vertices, faces, normals, signal = bumpy
    rot, shift, scale = rotation(rng), rng.normal(size=3) * 10, 2.5
    t = 0.02
    for k in (1, 3, 6):
        base = np.abs(engine.mahf(vertices, faces, normals, signal, t, k=k, variant="laguerre"))
        framed = np.abs(engine.mahf(vertices, faces, normals, signal, t, k=k, variant="laguerre",
                                    frames=rng.normal(size=vertices.shape)))
        moved = np.abs(engine.mahf((vertices @ rot.T) * scale + shift, faces, normals @ rot.T,
                                   signal, t * scale**2, k=k, variant="laguerre"))
        np.testing.assert_allclose(framed, base, rtol=1e-8, atol=1e-12 * base.max())
        # (rho / sigma)^k has no unit: the scaled mesh at the scaled t gives the same |r|
        np.testing.assert_allclose(moved, base, rtol=1e-6, atol=1e-9 * moved.max())


def test_laguerre_order_one_is_sigma_times_the_tangential_gradient_on_a_plane():
    """On a plane, sum_j H_ij (p_j - p_i) s_j = 2t grad(H s) (a Gaussian's derivative), so
    with the profile over sigma = sqrt(2 t) the response is sigma grad(H s)."""
    vertices, faces = grid_mesh(61, lattice="square")
    x, y = vertices[:, 0], vertices[:, 1]
    image = np.sin(0.3 * x + 0.2 * y) + np.exp(-((x - 25) ** 2 + (y - 35) ** 2) / 30)
    normals = np.tile([0.0, 0.0, 1.0], (len(vertices), 1))
    t = 5.0
    r = engine.mahf(vertices, faces, normals, image, t, k=1, variant="laguerre")
    smooth = engine.HeatKernel(vertices, faces).diffuse(image, [t])[0].reshape(61, 61)
    gy, gx = np.gradient(smooth)       # vertex (i, j) is at x = j, y = i
    inside = (slice(18, 43), slice(18, 43))
    expected = (np.sqrt(2 * t) * (gx + 1j * gy))[inside]
    frame = MahfSolver(vertices, faces, normals)
    # the response is in the tangent frame (e1, e2) = (x, y) up to a rotation fixed per vertex
    rotation_ = (frame.e1[:, 0] + 1j * frame.e1[:, 1]).reshape(61, 61)[inside]
    got = r.reshape(61, 61)[inside] * rotation_
    assert np.abs(got - expected).max() < 0.03 * np.abs(expected).max()


@pytest.mark.slow
def test_laguerre_accuracy_on_a_scan_for_the_orders_it_states():
    """The expansion cancels like (mesh size / sigma)^k: on the 86k face scan at t = 10 h² it
    holds 1e-4 up to k = 3 (the docstring's statement), against kernel rows computed apart."""
    from conftest import load_sample

    vertices, faces, normals = load_sample("rangemaps/face000.ply")
    h = engine.mean_edge_length(vertices, faces)
    t = 10 * h * h
    signal = np.sin(vertices[:, 0] / (20 * h)) + (vertices[:, 1] > np.median(vertices[:, 1]))
    solver = MahfSolver(vertices, faces, normals, tol=1e-12)
    rows = np.random.default_rng(0).choice(len(vertices), 20, replace=False)
    # reference rows far more accurate than the default
    reference = engine.HeatKernel(vertices, faces, tol=1e-12, accuracy=1e-12)
    block = reference.block(rows, [t], method="chebyshev")
    offsets = engine.frames.tangent_offsets(vertices, rows, block.cols, solver.e1, solver.e2)
    out = solver.responses({"s": signal}, t, [1, 2, 3], variant="laguerre")
    for k in (1, 2, 3):
        explicit = (block.values[0] * (offsets / np.sqrt(2 * t))**k) @ signal[block.cols]
        assert np.abs(out["s", t, k][rows] - explicit).max() < 1e-4 * np.abs(explicit).max()


@pytest.mark.parametrize("stiff", [False, True])
def test_patch_wise_laguerre_equals_the_whole_mesh_diffusion(stiff):
    """What a cluster runs (each cluster of nodes diffused over its own patch, zero beyond a
    halo) against the whole-mesh diffusion: equal within the kernel's tol, for orders 1-3, on
    a grid cut into many patches; with near-coincident vertices too (merged nodes)."""
    vertices, faces = grid_mesh(121)
    if stiff:  # every 7th vertex almost onto its neighbour: stiff edges, merged into nodes
        moved = np.arange(0, len(vertices) - 1, 7)
        moved = moved[(moved + 1) % 121 != 0]
        vertices[moved] = vertices[moved + 1] - [1e-4, 0.0, 0.0]
    x, y = vertices[:, 0], vertices[:, 1]
    image = np.sin(0.3 * x) + (x + 0.5 * y > 80) + np.exp(-((x - 40) ** 2 + (y - 60) ** 2) / 50)
    normals = np.tile([0.0, 0.0, 1.0], (len(vertices), 1))
    solver = MahfSolver(vertices, faces, normals, workers=2)
    assert solver.kernel.aggregation.merged == stiff
    context = laguerre.Context(solver.kernel, solver.points, solver.e1, solver.e2,
                               image[:, None], [1, 2, 3])
    times = np.array([1.5])
    whole, _ = laguerre.responses(context, times)
    done = []
    patched = laguerre.patchwise(context, times, "chebyshev",
                                 lambda k, total: done.append(total))
    assert done[-1] >= 4   # really cut into patches
    for a in range(3):
        peak = np.abs(whole[0, a]).max()
        assert np.abs(patched[0, a] - whole[0, a]).max() <= solver.kernel.tol * peak


def test_patch_wise_laguerre_grows_a_halo_too_small(monkeypatch):
    """The halo is checked by the heat that reaches the patch's edge, not assumed: with a
    halo far too small (a tail of tol^0.5), the check grows it until the result is the
    whole-mesh one within tol; without the check the same halo is off by far more."""
    vertices, faces = grid_mesh(121)
    x, y = vertices[:, 0], vertices[:, 1]
    image = np.sin(0.3 * x) + (x + 0.5 * y > 80)
    normals = np.tile([0.0, 0.0, 1.0], (len(vertices), 1))
    solver = MahfSolver(vertices, faces, normals, workers=2)
    context = laguerre.Context(solver.kernel, solver.points, solver.e1, solver.e2,
                               image[:, None], [1])
    times = np.array([1.5])
    whole, _ = laguerre.responses(context, times)
    peak = np.abs(whole[0, 0]).max()
    monkeypatch.setattr(laguerre, "LAGUERRE_HALO_POWER", 0.5)
    errors = {}
    for check, leak in (("checked", laguerre.LAGUERRE_LEAK), ("assumed", np.inf)):
        monkeypatch.setattr(laguerre, "LAGUERRE_LEAK", leak)
        patched = laguerre.patchwise(context, times, "chebyshev")
        errors[check] = np.abs(patched[0, 0] - whole[0, 0]).max() / peak
    assert errors["checked"] <= 0.01 * solver.kernel.tol
    assert errors["assumed"] > solver.kernel.tol
