"""One partition of a mesh and its halo, as a cluster's worker holds it (see :mod:`.partitions`).

A partition is read from a file every worker sees: its core (a set of the mesh's vertices),
every vertex within a margin of the core's box, and the faces among them. Its operator is
built where it is read, with the whole mesh's figures given (the kind, the medians the
stiff-edge merging compares with, the mollification, the spectral bound, the length scale
and the smallest row peaks), so that its rows are the whole mesh's wherever every face they
depend on is in it: at the *complete* vertices (all their faces inside), and at the nodes at
least :data:`BORDER` hops from every node of an incomplete vertex (their *depth*). Work that
would read a node of less depth (a patch, a diffusion's reach) is refused, and the client
gives it a larger partition.

The stages are pure functions, each of the last one's result, so that a worker lost is
repaired by Dask running them again from the file: :func:`read_region` (the Laplacian) ->
:func:`merge_nodes` (the nodes and their symmetric operator) -> :func:`make_part` (a
:class:`.heat.HeatKernel` of the partition). Everything a partition reports (its figures, a
product with the operator, its rows and responses) is named by global vertex ids and by its
nodes' *keys*, each node's smallest global vertex id.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from .coarsen import Aggregation, aggregate_stiff
from .expm import largest_eigenvalue, symmetric_operator
from .frames import tangent_frames
from .heat import HeatKernel
from .laplacian import laplacian, robust_laplacian_of, without_round_off
from .operators import Operator, length_ratios
from .parallel import single_threaded
from .patches import EscapedError, Patch, hop_levels
from .spectral import PatchWork, patch_block, submatrix
from .sums import harmonic_sums

# hops from the nodes of incomplete vertices within which a node's row is not trusted (the
# merging of stiff edges near the partition's edge may differ from the whole mesh's)
BORDER = 3
# depth given to nodes no incomplete vertex's node reaches
FAR = np.iinfo(np.int64).max // 4


def held_bytes(value: Any, seen: set[int] | None = None) -> int:
    """The bytes ``value`` holds in numpy arrays, sparse matrices and k-d trees, through
    the attributes of the project's objects (each array once)."""
    seen = set() if seen is None else seen
    if id(value) in seen:
        return 0
    seen.add(id(value))
    if isinstance(value, np.ndarray):
        return int(value.nbytes) if value.base is None or id(value.base) not in seen else 0
    if sp.issparse(value):
        return sum(held_bytes(getattr(value, name, None), seen)
                   for name in ("data", "indices", "indptr", "row", "col"))
    if isinstance(value, cKDTree):
        # its points, its index and about as much again in nodes
        return 2 * (held_bytes(value.data, seen) + held_bytes(value.indices, seen))
    if isinstance(value, (list, tuple)):
        return sum(held_bytes(item, seen) for item in value)
    if type(value).__module__.startswith("pymeshlab_filters") and hasattr(value, "__dict__"):
        return sum(held_bytes(item, seen) for item in vars(value).values())
    return 0


class Sized:
    """Objects whose size (``sys.getsizeof``) is the arrays they hold: Dask's memory
    accounting and work stealing then see a partition's hundreds of MB, and never move one
    to another worker for a task of a second."""

    def __sizeof__(self) -> int:
        return object.__sizeof__(self) + held_bytes(self)


@dataclass(frozen=True)
class Region(Sized):
    """A partition read from its file, with its Laplacian.

    Attributes
    ----------
    path : str, the file
    ids : (V,) int, the global ids of its vertices, increasing (so that every order among
        them is the whole mesh's)
    points : (V, 3) float
    faces : (F, 3) int, into ``points``
    complete : (V,) bool, the vertices all of whose faces are in the partition
    core : (V,) bool, the vertices the partition answers for
    box : (2, 3) float, the box its vertices were taken from (lower, upper corner)
    kind : str, ``"cotan"`` or ``"robust"``
    L, M : its stiffness ``(V, V)`` and mass ``(V,)`` (``L`` and ``faces`` are None once its
        nodes are merged: :func:`merge_nodes`)
    """

    path: str
    ids: NDArray[np.int64]
    points: NDArray[np.float64]
    faces: NDArray[np.int64] | None
    complete: NDArray[np.bool_]
    core: NDArray[np.bool_]
    box: NDArray[np.float64]
    kind: str
    L: sp.csr_matrix | None
    M: NDArray[np.float64]


def write_region(path: str, points: NDArray[np.float64], faces: NDArray[np.int64],
                 valence: NDArray[np.int64], core: NDArray[np.int64], margin: float) -> None:
    """Write the file (``numpy.savez``, the arrays :class:`Region` reads) of the partition
    of the mesh ``points`` ``(N, 3)``, ``faces`` ``(F, 3)`` (``valence`` ``(N,)``: each
    vertex's faces) whose core is the sorted vertex ids ``core``: the faces with a vertex
    within ``margin`` of the core's box, and their vertices (so that every vertex in the box
    is in the partition with all its faces)."""
    lower = points[core].min(axis=0) - margin
    upper = points[core].max(axis=0) + margin
    inside = ((points >= lower) & (points <= upper)).all(axis=1)
    faces = faces[inside[faces].any(axis=1)]
    used = np.zeros(len(points), bool)
    used[faces] = True
    ids = np.flatnonzero(used)
    mine = np.zeros(len(ids), bool)
    mine[np.searchsorted(ids, core)] = True
    position = np.cumsum(used, dtype=faces.dtype)   # (as narrow as the faces)
    position -= 1
    faces = position[faces]
    complete = np.bincount(faces.ravel(), minlength=len(ids)) == valence[ids]
    with open(path, "wb") as stream:
        np.savez(stream, ids=ids, points=points[ids], faces=faces, complete=complete,
                 core=mine, box=np.stack([lower, upper]))


def read_region(path: str, kind: str, epsilon: float | None = None) -> Region:
    """A partition's file and its Laplacian of ``kind`` (``"robust"``: with the whole mesh's
    mollification ``epsilon``)."""
    if not Path(path).exists():
        raise FileNotFoundError(f"no partition file {path} on this worker: the partitions' "
                                "folder must be one every worker sees")
    with np.load(path) as data:
        arrays = {name: data[name] for name in data.files}
    points, faces = arrays["points"], arrays["faces"]
    if kind == "cotan":
        L, M = laplacian(points, faces, kind="cotan")
    elif kind == "robust":
        L, M = robust_laplacian_of(points, faces, epsilon=epsilon)
        L = without_round_off(L)
    else:
        raise ValueError(f"a partition's Laplacian is cotan or robust, not {kind!r}")
    return Region(path, arrays["ids"], points, faces, arrays["complete"], arrays["core"],
                  arrays["box"], kind, L, M)


def laplacian_figures(region: Region) -> dict[str, NDArray]:
    """What the whole mesh's medians are reduced from, over the edges and vertices this
    partition answers for (an edge by its first vertex, in the core, both ends complete):
    ``stiffness`` (the edges' ``w (1/M_i + 1/M_j)``), ``mass`` and ``ratio`` (the length
    scale's per-vertex figure, :func:`.operators.length_ratios`) of the core, whether a
    weight is ``negative`` (merged nodes' weights are then not softened), and how many core
    vertices are ``incomplete`` (none, unless the margin is too thin)."""
    W = -sp.triu(region.L, k=1).tocoo()
    i, j = W.row, W.col
    mine = region.core[i] & region.complete[i] & region.complete[j]
    M = region.M
    stiffness = (W.data * (1 / M[i] + 1 / M[j]))[mine]
    return {"stiffness": stiffness, "mass": M[region.core],
            "negative": bool((W.data[mine] < 0).any()),
            "ratio": length_ratios(region.points, region.L, M)[region.core],
            "incomplete": int((region.core & ~region.complete).sum())}


def whole_medians(figures: list[dict[str, Any]]
                  ) -> tuple[tuple[float, float], bool, float, bool]:
    """The whole mesh's figures from every partition's :func:`laplacian_figures`: the
    medians (positive edge stiffness, vertex mass), whether an edge is positive, the length
    scale (the median positive ratio, 1 without one) and whether merged weights soften (no
    negative weight). Each temporary is dropped as soon as its median is taken."""
    stiffness = np.concatenate([f["stiffness"] for f in figures])
    stiffness = stiffness[stiffness > 0]
    positive = bool(stiffness.size)
    stiff = float(np.median(stiffness)) if positive else 0.0
    del stiffness
    mass = float(np.median(np.concatenate([f["mass"] for f in figures])))
    ratio = np.concatenate([f["ratio"] for f in figures])
    ratio = ratio[ratio > 0]
    scale = float(np.median(ratio)) if ratio.size else 1.0
    return (stiff, mass), positive, scale, not any(f["negative"] for f in figures)


def in_order(rank: NDArray[np.int64], pieces: list[NDArray]) -> NDArray:
    """``np.concatenate(pieces)[order]`` for the ``order`` whose inverse is ``rank`` ``(K,)``:
    each piece's rows put straight where they sort, without the concatenated copy."""
    out = np.empty((len(rank), *pieces[0].shape[1:]), pieces[0].dtype)
    start = 0
    for piece in pieces:
        out[rank[start:start + len(piece)]] = piece
        start += len(piece)
    return out


@dataclass(frozen=True)
class Nodes(Sized):
    """A partition's merged nodes.

    Attributes
    ----------
    region : :class:`Region`
    aggregation : :class:`.coarsen.Aggregation`
    S : (K, K) csr, the nodes' symmetric operator
    keys : (K,) int, each node's smallest global vertex id
    owned : (K,) bool, the nodes whose key is in the core (each node of the mesh is owned
        by one partition)
    depth : (K,) int, hops from the nodes of incomplete vertices
    """

    region: Region
    aggregation: Aggregation
    S: sp.csr_matrix
    keys: NDArray[np.int64]
    owned: NDArray[np.bool_]
    depth: NDArray[np.int64]


def merge_nodes(region: Region, medians: tuple[float, float], stiffness_limit: float,
                soften: bool) -> Nodes:
    """The partition's stiff edges merged against the whole mesh's ``medians`` (edge
    stiffness, mass) and answer to ``soften`` (:func:`.coarsen.aggregate_stiff`), and its
    nodes' symmetric operator."""
    aggregation = aggregate_stiff(region.L, region.M, region.points, stiffness_limit,
                                  medians=medians, soften=soften)
    S = symmetric_operator(aggregation.L, aggregation.M)
    first = aggregation.first_members()
    border = np.unique(aggregation.label[~region.complete])
    depth = hop_levels(S, border) if border.size else np.full(len(first), -1)
    depth = np.where(depth < 0, FAR, depth)
    # the vertices' Laplacian and faces are not read again (the nodes' is aggregation.L)
    kept = dataclasses.replace(region, L=None, faces=None)
    return Nodes(kept, aggregation, S, region.ids[first], region.core[first], depth)


def node_figures(nodes: Nodes) -> dict[str, Any]:
    """What the client assembles the whole mesh's nodes from: every node's ``keys``; of the
    owned ones their ``centroid``, ``mass`` and ``members`` (vertex count), the largest
    ``diagonal`` and absolute row sum (``gershgorin``) of ``S``, its entries (``nnz``) and
    the least ``depth``; and
    each core vertex's node key (``core_keys``)."""
    owned = nodes.owned
    S = nodes.S
    rows = np.asarray(abs(S).sum(axis=1)).ravel()
    aggregation = nodes.aggregation
    members = np.bincount(aggregation.label, minlength=len(nodes.keys))
    return {"keys": nodes.keys, "owned": owned,
            "centroid": aggregation.centroids(nodes.region.points)[owned],
            "mass": aggregation.M[owned], "members": members[owned],
            "diagonal": float(S.diagonal()[owned].max(initial=0.0)),
            "gershgorin": float(rows[owned].max(initial=0.0)),
            "depth": int(nodes.depth[owned].min(initial=FAR)),
            "nnz": int(np.diff(S.indptr)[owned].sum()),
            "core_keys": nodes.keys[aggregation.label[nodes.region.core]]}


def product(nodes: Nodes, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(S x)`` at the owned nodes, ``x`` ``(K,)`` over the partition's nodes (one step of
    the whole mesh's Lanczos iteration)."""
    return (nodes.S @ x)[nodes.owned]


@dataclass(frozen=True)
class Part(Sized):
    """A partition ready for work: its nodes and its :class:`.heat.HeatKernel`."""

    nodes: Nodes
    kernel: HeatKernel

    def admit(self, patch: Patch, halo: float) -> bool:
        """Whether a patch's rows are the whole mesh's: its ball inside the partition's box
        and every node of it at least :data:`BORDER` deep."""
        kernel = self.kernel
        centre = kernel.nodes[patch.rows].mean(axis=0)
        spread = float(np.sqrt(((kernel.nodes[patch.rows] - centre) ** 2).sum(axis=1).max()))
        box = self.nodes.region.box
        inside = bool((centre - spread - halo >= box[0]).all()
                      and (centre + spread + halo <= box[1]).all())
        return inside and int(self.nodes.depth[patch.cols].min()) >= BORDER


def make_part(nodes: Nodes, figures: dict[str, Any]) -> Part:
    """The partition's kernel on the whole mesh's ``figures``: ``kind``, ``bound``,
    ``length_scale``, ``small_mass``, ``tol``, ``accuracy``, ``cluster_size``, ``rows``
    (whether it serves kernel rows: its k-d tree and spatially numbered copy). Its ``L``
    is the nodes' (the vertices' is not kept)."""
    region = nodes.region
    chosen = Operator(figures["kind"], nodes.aggregation.L, region.M, figures["length_scale"],
                      nodes.aggregation, nodes.S, figures["bound"])
    kernel = HeatKernel.of_operator(region.points, chosen, tol=figures["tol"],
                                    accuracy=figures["accuracy"], method="chebyshev",
                                    cluster_size=figures["cluster_size"],
                                    small_mass=figures["small_mass"], rows=figures["rows"])
    return Part(nodes, kernel)


def patch_ratio(part: Part, rows: NDArray[np.int64], times: NDArray) -> float:
    """A patch's top eigenvalue over the whole mesh's bound (the sample that decides whether
    patches take their own: :func:`.spectral.patch_bounds_pay`)."""
    kernel = part.kernel
    patch = kernel.patch(rows, times)
    if not part.admit(patch, kernel.halo(float(times.max()))):
        raise EscapedError("a sampled patch leaves its partition")
    return largest_eigenvalue(submatrix(kernel, patch.cols)) / kernel.bound


@dataclass(frozen=True)
class Frame:
    """A query's per-vertex inputs on a partition: its ``points`` ``(V, 3)``, the stacked
    signal ``(V, C)``, and the frames of any of its vertices (:meth:`frames`), made from the
    query's unit normals and reference directions where they are asked for."""

    points: NDArray[np.float64]
    stacked: NDArray[np.float64]
    ids: NDArray[np.integer]
    maps: tuple[NDArray[np.float64], ...]

    def frames(self, vertices: NDArray[np.integer]) -> tuple[NDArray, NDArray]:
        """``(e1, e2)`` ``(R, 3)`` at the partition's ``vertices``, row by row as the local
        run makes them (:func:`.frames.tangent_frames`), so the same numbers: read from the
        query's memory-mapped normals (and reference directions, where it has them), so
        that a partition holds no ``(V, 3)`` frames, only a block's."""
        if not self.maps:
            raise ValueError("this query has no normals: its frames cannot be made")
        ids = self.ids[vertices]
        return tangent_frames(*(mapped[ids] for mapped in self.maps))


@functools.lru_cache(maxsize=4)
def _inputs(query: str, path: str) -> NDArray[np.float64]:
    """The query's stacked signal at a partition's vertices ``(V, C)``."""
    with np.load(path) as data:
        ids = data["ids"]
    return np.load(f"{query}/stacked.npy", mmap_mode="r")[ids]


def forget_inputs() -> None:
    """Drop the queries' inputs this worker read (:func:`frame`'s cache), once its query is
    over: a cache entry holds a partition's ``(V, C)`` signal for as long as it stays, four
    of them at most."""
    _inputs.cache_clear()


def frame(part: Part, query: str) -> Frame:
    """The query's inputs (written by the client in the folder ``query``) at this
    partition's vertices, the signal read once per worker process, the normals and
    reference directions mapped once per task (not per cluster: 0.6 ms each time)."""
    region = part.nodes.region
    maps = tuple(np.load(path, mmap_mode="r") for path in
                 (Path(query) / "normals.npy", Path(query) / "reference.npy") if path.exists())
    return Frame(region.points, _inputs(query, region.path), region.ids, maps)


def paper_task(part: Part, query: str, items: list[tuple], orders: list[int]) -> list[tuple]:
    """The paper variant's responses of several clusters: for each item ``(number, rows
    (local nodes), times, method, local_bound)``, ``(number, vertices (global ids), (T, K,
    R, C) complex, support (T,))``, or ``(number, None, None, None)`` where its patch
    leaves the partition."""
    single_threaded()
    if not items:
        return []
    inputs = frame(part, query)
    # the frames of every row the clusters may have, made at once (row by row: the same
    # numbers as a block's own; a call costs 0.1-0.2 ms, as many as the frames of 64 rows)
    nodes = np.unique(np.concatenate([item[1] for item in items]))
    rows_at = np.unique(part.kernel.aggregation.members(nodes)[0])
    e1, e2 = inputs.frames(rows_at)
    out = []
    for number, rows, times, method, local in items:
        try:
            block = patch_block(part.kernel, PatchWork(rows, times, method, local),
                                admit=part.admit)
        except EscapedError:
            out.append((number, None, None, None))
            continue
        at = np.searchsorted(rows_at, block.rows)
        vertices, values, count = harmonic_sums(inputs.points, None, None, block,
                                                inputs.stacked, orders,
                                                frames=(e1[at], e2[at]))
        out.append((number, part.nodes.region.ids[vertices], values, count))
    return out


def diffusion_task(part: Part, query: str, what: str, times: NDArray, orders: list[int],
                   box: tuple[NDArray, float], reach: int) -> tuple[NDArray, NDArray] | int:
    """The Laguerre responses ``(T, K, V, C)`` (``what="laguerre"``, monomials on the whole
    mesh's unit ``box``: centre and scale) or MHW ``(T, V, C)`` (``"mhw"``) at the core's
    vertices, by Chebyshev diffusion over the partition, exact where the recursion's
    ``reach`` (its degree, one more for MHW's Laplacian) stays among trusted nodes: their
    global ids and values; else the least depth of the core's nodes, for a larger
    partition."""
    from . import laguerre

    single_threaded()
    nodes, kernel = part.nodes, part.kernel
    region = nodes.region
    core_nodes = np.unique(nodes.aggregation.label[region.core])
    least = int(nodes.depth[core_nodes].min())
    if least < reach + BORDER:
        return least
    inputs = frame(part, query)
    core = region.core
    if what == "mhw":
        values = kernel.mexican_hat(inputs.stacked, times)[:, core]
        return region.ids[core], values
    centre, scale = box
    q = (region.points - centre) / scale
    exponents = laguerre._exponents(max(orders))
    fields = laguerre._monomial_fields(q, inputs.stacked, exponents)
    diffused = kernel.diffuse(fields.reshape(len(q), -1), times, method="chebyshev")
    diffused = diffused[:, core].reshape(len(times), int(core.sum()), len(exponents), -1)
    e1, e2 = inputs.frames(np.flatnonzero(core))
    axis = e1 + 1j * e2
    return region.ids[core], laguerre.combine(q[core], scale, axis, diffused, exponents,
                                              orders, times)
