"""``mahf figures OUTDIR``: the paper's figures, on bundled or generated meshes, with a page."""

from __future__ import annotations

import argparse
import html
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pymeshlab
from numpy.typing import NDArray

from . import engine
from .cleaning import preprocess
from .filters import mesh_arrays
from .render import render
from .samples import bundled_mesh
from .signals import luminance


@dataclass
class Picture:
    figure: str
    file: str
    caption: str
    parameters: str


@dataclass
class Mesh:
    vertices: NDArray
    faces: NDArray
    normals: NDArray
    ms: pymeshlab.MeshSet

    @property
    def h2(self) -> float:
        return engine.mean_edge_length(self.vertices, self.faces) ** 2


def load(name: str) -> Mesh:
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(bundled_mesh(name)))
    preprocess(ms)
    vertices, faces, normals = mesh_arrays(ms.current_mesh())
    assert faces is not None
    return Mesh(vertices, faces, normals, ms)


def sphere(subdiv: int = 4) -> Mesh:
    ms = pymeshlab.MeshSet()
    ms.create_sphere(radius=1.0, subdiv=subdiv)
    m = ms.current_mesh()
    v = m.vertex_matrix() / np.linalg.norm(m.vertex_matrix(), axis=1, keepdims=True)
    return Mesh(v, m.face_matrix().copy(), v.copy(), ms)


class Book:
    """Collects the pictures and writes them with an index page."""

    def __init__(self, folder: Path, log: Callable[[str], None]) -> None:
        self.folder = folder
        self.pictures: list[Picture] = []
        self.log = log

    def add(self, figure: str, file: str, mesh: Mesh, values: NDArray, caption: str,
            parameters: str, *, label: str = "R²", symmetric: bool = False,
            colormap: str = "viridis", view: str = "front", range_of: NDArray | None = None,
            percentiles: tuple[float, float] = (1.0, 99.0)) -> None:
        render(mesh.vertices, mesh.faces, values, self.folder / file, title=caption,
               label=label, symmetric=symmetric, colormap=colormap, view=view,
               range_of=range_of, percentiles=percentiles)
        self.pictures.append(Picture(figure, file, caption, parameters))
        self.log(f"  {file}")

    def write_index(self) -> Path:
        rows = []
        current = None
        for p in self.pictures:
            if p.figure != current:
                if current is not None:
                    rows.append("</div>")
                rows.append(f"<h2>{html.escape(p.figure)}</h2><div class='row'>")
                current = p.figure
            rows.append(f"<figure><img src='{html.escape(p.file)}' alt='{html.escape(p.caption)}'>"
                        f"<figcaption>{html.escape(p.caption)}<br><code>"
                        f"{html.escape(p.parameters)}</code></figcaption></figure>")
        rows.append("</div>")
        page = ("<!doctype html><html><head><meta charset='utf-8'><title>MAHF: the paper's "
                "figures</title><style>body{font-family:sans-serif;margin:2em}"
                ".row{display:flex;flex-wrap:wrap;gap:1em}figure{margin:0;width:360px}"
                "img{width:100%}figcaption{font-size:.85em}</style></head><body>"
                "<h1>Multiscale Anisotropic Harmonic Filters: the paper's figures</h1>"
                "<p>Made by <code>mahf figures</code>; t is in units of the mean edge length "
                "squared unless stated.</p>" + "".join(rows) + "</body></html>")
        path = self.folder / "index.html"
        path.write_text(page, encoding="utf-8")
        return path


def kernel_row(mesh: Mesh, vertex: int, times: NDArray) -> NDArray:
    """``H_t[vertex, :]`` for each time, ``(T, N)``."""
    kernel = engine.HeatKernel(mesh.vertices, mesh.faces, tol=1e-6)
    block = kernel.block([vertex], times)
    out = np.zeros((len(times), len(mesh.vertices)))
    out[:, block.cols] = block.values[:, 0]
    return out


def away_from_border(mesh: Mesh, distance: float) -> NDArray[np.bool_]:
    """Vertices farther than ``distance`` from the mesh's boundary edges."""
    from scipy.spatial import cKDTree

    edges = np.sort(np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]],
                                    mesh.faces[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    border = np.unique(unique[counts == 1])
    if border.size == 0:
        return np.ones(len(mesh.vertices), bool)
    gap, _ = cKDTree(mesh.vertices[border]).query(mesh.vertices)
    return gap > distance


def make_figures(folder: Path, log: Callable[[str], None] = print) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    book = Book(folder, log)

    log("Fig. 1, 3: heat kernel and MAHFs on a sphere")
    ball = sphere(4)
    pole = int(np.argmax(ball.vertices[:, 2] + 0.3 * ball.vertices[:, 0]))
    times = np.array([5.0, 25.0, 50.0, 100.0])
    rows = kernel_row(ball, pole, times * ball.h2)
    _, mass = engine.laplacian(ball.vertices, ball.faces)
    for t, row in zip(times, rows, strict=True):
        # the symmetric kernel K_t = H_t M^-1 of eq. (5), free of the vertex areas
        book.add("Fig. 1 — heat kernel on a sphere", f"fig1_heat_kernel_t{t:g}.png", ball,
                 row / mass, f"K_t(i, ·), t = {t:g}", f"icosphere 2562 vertices, cotan, t={t:g}",
                 label="K_t", colormap="magma", view="iso", percentiles=(0.0, 100.0))
    row50 = kernel_row(ball, pole, np.array([50.0 * ball.h2]))[0]
    everyone = np.arange(len(ball.vertices))
    theta = engine.azimuths(ball.vertices, ball.normals, np.full_like(everyone, pole), everyone)
    for k in range(4):
        values = row50 * np.cos(k * theta)
        if k:
            values[pole] = 0.0
        book.add("Fig. 3 — MAHFs on a sphere", f"fig3_mahf_sphere_k{k}.png", ball, values,
                 f"h_R^(k) = K_t cos(k θ), k = {k}", f"t=50, k={k}", label="h_R",
                 symmetric=k > 0, colormap="coolwarm" if k else "magma", view="iso")

    log("Fig. 4, 5: two-level and multiscale signals on the bunny")
    bunny = load("bunny10k_textured.obj")
    solver = engine.MahfSolver(bunny.vertices, bunny.faces, bunny.normals)
    x, y = bunny.vertices[:, 0], bunny.vertices[:, 1]
    two_level = (y > np.median(y)).astype(float)
    steep = (x > np.percentile(x, 70)).astype(float)
    diffuse = 0.5 * (1 + np.sin(2 * np.pi * (y - y.min()) / (0.6 * np.ptp(y))))
    diffuse[x > np.percentile(x, 55)] = 0.0
    multiscale = steep + diffuse * (x < np.percentile(x, 55))
    lum = luminance(bunny.ms.current_mesh())
    t5, t10, t30 = 5 * bunny.h2, 10 * bunny.h2, 30 * bunny.h2
    # every uncentred figure of the bunny from one pass over its kernel rows
    out = solver.responses({"two": two_level, "s": multiscale, "n": bunny.normals, "lum": lum},
                           [t5, t10, t30], 1)
    book.add("Fig. 4 — MAHF on a two-level signal", "fig4a_two_level_signal.png", bunny,
             two_level, "input signal (two levels)", "bunny10k_textured.obj", label="s")
    book.add("Fig. 4 — MAHF on a two-level signal", "fig4b_two_level_r2.png", bunny,
             engine.squared_modulus(out["two", t5, 1]), "output R², t = 5, k = 1",
             "t=5, k=1, cotan")
    book.add("Fig. 5 — multiscale analysis", "fig5a_multiscale_signal.png", bunny, multiscale,
             "input: a steep step (right) and a diffuse wave (left)", "", label="s")
    for t in (5, 30):
        book.add("Fig. 5 — multiscale analysis", f"fig5_multiscale_t{t}.png", bunny,
                 engine.squared_modulus(out["s", t * bunny.h2, 1]), f"R², t = {t}",
                 f"t={t}, k=1")

    log("Fig. 6, 7: the normal field, R²_N against MHW")
    rn = out["n", t10, 1]
    for c, axis in enumerate("xyz"):
        book.add("Fig. 6 — normal components and their R²", f"fig6_n{axis}.png", bunny,
                 bunny.normals[:, c], f"n_{axis}", "", label=f"n_{axis}", symmetric=True,
                 colormap="coolwarm")
    for c, axis in enumerate("xyz"):
        book.add("Fig. 6 — normal components and their R²", f"fig6_r2_{axis}.png", bunny,
                 engine.squared_modulus(rn[:, c]), f"R²_{axis}, t = 10", "t=10, k=1")
    book.add("Fig. 7 — normal field variation: MAHF against MHW", "fig7a_mahf_r2n.png", bunny,
             engine.squared_modulus(rn), "MAHF R²_N = R²_x + R²_y + R²_z", "t=10, k=1")
    w = solver.mhw(bunny.normals, t10)
    book.add("Fig. 7 — normal field variation: MAHF against MHW", "fig7b_mhw.png", bunny,
             (w**2).sum(axis=1), "MHW, sum of squared components", "t=10", label="w²")

    log("Fig. 8: normal field variation on the face range map")
    face = load("rangemaps/face000.ply")
    face_solver = engine.MahfSolver(face.vertices, face.faces, face.normals)
    rf = face_solver.response(face.normals, 10 * face.h2, k=1)
    inner = away_from_border(face, 4 * np.sqrt(20 * face.h2))
    book.add("Fig. 8 — face: normal field variation", "fig8a_face_mesh.png", face,
             face.normals[:, 2], "face000.ply (86k vertices), n_z", "", label="n_z",
             colormap="gray")
    book.add("Fig. 8 — face: normal field variation", "fig8b_face_r2n.png", face,
             engine.squared_modulus(rf), "R²_N, t = 10 (colours ranged away from the "
             "scan's borders)", "t=10, k=1", range_of=inner)

    log("Fig. 9, 10: texture luminance, R²_L and the fusion")
    book.add("Fig. 9 — luminance of the texture", "fig9a_luminance.png", bunny, lum,
             "texture luminance (Rec. 709)", "TextureDouble_A.png", label="Y", colormap="gray")
    centred = solver.responses({"lum": lum, "n": bunny.normals}, t10, 1, centered=True)
    for centered, responses in ((False, out), (True, centred)):
        r2l = engine.squared_modulus(responses["lum", t10, 1])
        r2n = engine.squared_modulus(responses["n", t10, 1])
        how, tag = ("centered: s_j - s_i", "_centered") if centered else ("the paper's filter", "")
        book.add("Fig. 9 — luminance of the texture", f"fig9b_r2_luminance{tag}.png", bunny,
                 r2l, f"R²_L, t = 10 ({how})", f"t=10, k=1, centered={centered}", label="R²_L")
        book.add("Fig. 10 — fusion", f"fig10_fusion{tag}.png", bunny, r2l + r2n / 3,
                 f"R²_L + β R²_N, β = 1/3 ({how})", f"t=10, k=1, beta=1/3, centered={centered}")
    return book.write_index()


def figures_command(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="mahf figures",
                                     description="Reproduce the paper's figures as PNGs with "
                                                 "an index.html.")
    parser.add_argument("outdir", help="folder to write into (created)")
    parser.add_argument("-q", "--quiet", action="store_true")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    log = (lambda text: None) if args.quiet else print
    index = make_figures(Path(args.outdir), log)
    log(f"{len(list(index.parent.glob('*.png')))} pictures in "
        f"{time.perf_counter() - started:.0f} s")
    print(index)
    return 0
