"""The heat kernel of a mesh on a Dask cluster, partitioned: no machine holds its operator.

The client cuts the vertices into one core per worker thread (recursive median cuts), writes
each core with the faces within a margin of its box to a file in a folder every worker sees
(:mod:`.regions`), and keeps per-vertex and per-node arrays only: no sparse operator, no k-d
tree. Each worker builds its partitions' Laplacian, merged nodes and k-d tree. What is the
whole mesh's is reduced from what each partition reports of the vertices, edges and nodes it
answers for (each answers for one), so that it is the local run's to the bit:

- the kind (``auto``): zero-area faces (on the client), the diagonal and the bound;
- the stiff-edge merging's medians (edge stiffness, vertex mass) and whether it softens
  (no negative weight), over every partition's edges and core vertices; the robust
  Laplacian's mollification, from the client's faces;
- the length scale (a median of per-vertex figures), the smallest row peaks (5th percentile
  of the nodes' masses);
- the spectral bound: Lanczos on the whole mesh's nodes, its products ``S x`` done by the
  partitions, from the local run's start vector (keyed by each node's first vertex);
- the clusters of nodes the patches are computed for, cut on the nodes' centroids as
  locally, and whether patches take their own bound, from the same sample.

A partition's tasks run on its home worker (:mod:`.placement`); the queries are
:mod:`.partitioned`'s; a worker lost, its partitions are built again on the workers left.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from mahf.choices import DEFAULT_T, DEFAULT_TOL

from . import nodeset, partitioned, regions
from .coarsen import STIFFNESS_LIMIT
from .expm import chebyshev_degree, largest_eigenvalue
from .geometry import checked_faces, checked_vertices, mean_edge_length
from .heat import HeatKernel, as_times
from .intrinsic import whole_mollification
from .laplacian import face_areas
from .nodeset import ThinMarginError
from .operators import AUTO_COTAN_BOUND
from .parallel import on_this_host, release_freed_memory, worker_count
from .patches import spatial_clusters
from .placement import HomeLostError, Homes
from .spectral import DIFFUSION_ACCURACY, HALO_GROWTH

# a partition's margin grows by this much where work leaves it, at most MAX_GROWTHS times
GROWTH, MAX_GROWTHS = 1.5, 6
BLOCK = 1 << 18   # faces measured at a time on the client
DIRECTORY_VARIABLE = "MAHF_PARTITIONS_DIR"   # the folder every worker sees, where none is given
MIN_VERTICES = 2000   # meshes below this are not partitioned (one machine holds them easily)
ACCURACY = DEFAULT_TOL


class PartitionedKernel:
    """A mesh's heat kernel whose operator lives in partitions on a Dask cluster's workers.

    Parameters
    ----------
    vertices : (N, 3) float; faces : (F, 3) int (meshes only: a point cloud's kernel is
        replicated, :class:`.heat.HeatKernel`)
    client : distributed.Client
    kind : {"auto", "cotan", "robust"}
    method : {"auto", "chebyshev", "rational"}, for the paper variant's rows
    tol, accuracy, stiffness_limit, cluster_size : as :class:`.heat.HeatKernel`
    parts : int, optional, the partitions (default: the cluster's worker threads, at least 2)
    directory : str, optional, a folder every worker reads (by default
        ``MAHF_PARTITIONS_DIR``, else a temporary folder of the client's machine, which only
        a cluster whose workers are all on this machine may use); the kernel's files go in a
        folder of their own in it, removed with the kernel
    t_max : float, optional, the largest time the kernel will serve (length²; default
        ``10 h²``): the margins are cut for it, and grow for a larger one
    serves : {"rows", "diffusion", "both"}, what the margins are first cut for: the paper
        variant's rows (and k-d trees), whole-signal diffusion (the Laguerre variant, MHW:
        a margin as deep as the recursion's reach), or both; a query of the other kind
        rebuilds the partitions it needs

    Attributes
    ----------
    n, kind, bound, length_scale, tol, accuracy, method, small_mass, area : as a
        HeatKernel's
    points : (N, 3) float, the vertices, read from the kernel's folder (memory-mapped, as
        the centroids)
    box : the centre ``(3,)`` of the vertices and their largest distance from it on an axis
        (float): the box the diffusions' coordinates are scaled to
    keys : (K,) int, the whole mesh's nodes (each node's smallest vertex), sorted
    centroids : (K, 3) float, the nodes' centroids in the order of their keys, read from
        the kernel's folder (memory-mapped: the client holds them only while it cuts a
        query's clusters)
    label : (N,) int, each vertex's node
    parts : int; margins : list of float, each partition's
    taken : int, the last paper query's clusters done on a partition not their owner's
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike, *, client: Any,
                 kind: str = "auto", method: str = "auto", tol: float = DEFAULT_TOL,
                 accuracy: float = ACCURACY, stiffness_limit: float = STIFFNESS_LIMIT,
                 cluster_size: int | None = None, parts: int | None = None,
                 directory: str | None = None, t_max: float | None = None,
                 serves: str = "rows") -> None:
        if serves not in ("rows", "diffusion", "both"):
            raise ValueError(f"serves must be rows, diffusion or both, not {serves!r}")
        if kind not in ("auto", "cotan", "robust"):
            raise ValueError(f"a partitioned kernel's kind is auto, cotan or robust, not "
                             f"{kind!r}")
        if method not in ("auto", "chebyshev", "rational"):
            raise ValueError(f"a partitioned kernel's method is auto, chebyshev or rational, "
                             f"not {method!r}")
        # checked, not copied: the kernel's copy of the points is its folder's file
        points = np.ascontiguousarray(checked_vertices(vertices))
        self.n = len(points)
        # 4 bytes an index where they fit (int32 faces are used as given, not copied): the
        # client's largest array of the mesh; its other index arrays are as narrow
        self.index = np.int32 if self.n < 2**31 else np.int64
        self.faces = checked_faces(faces, self.n).astype(self.index, copy=False)
        if self.n < MIN_VERTICES:
            raise ValueError(f"a partitioned kernel is for meshes of {MIN_VERTICES} vertices "
                             f"or more, got {self.n}")
        self.workers = client
        self.homes = Homes(client)
        self.tol, self.accuracy, self.method = float(tol), float(accuracy), method
        self.stiffness_limit = float(stiffness_limit)
        self.cluster_size = cluster_size
        self.h = mean_edge_length(points, self.faces)
        self.valence = np.bincount(self.faces.ravel(), minlength=self.n).astype(self.index)
        if (self.valence == 0).any():
            raise ValueError(f"{int((self.valence == 0).sum())} vertices belong to no face "
                             f"(first: vertex {int(np.flatnonzero(self.valence == 0)[0])}); "
                             "remove unreferenced vertices")
        size = math.ceil(self.n / int(parts or max(2, worker_count(client))))
        self.cores = [np.sort(core).astype(self.index)
                      for core in spatial_clusters(points, size)]
        self.parts = len(self.cores)
        directory = directory or os.environ.get(DIRECTORY_VARIABLE) or None
        if directory is None:
            remote = [address for address in client.scheduler_info()["workers"]
                      if not on_this_host(address)]
            if remote:
                raise ValueError(f"the cluster has workers on other hosts ({remote[0]}): give "
                                 f"directory= (or {DIRECTORY_VARIABLE}) a folder every "
                                 "worker sees, for the partitions' files")
        # a folder of its own (in the shared one, where given), removed with the kernel
        self.directory = Path(tempfile.mkdtemp(prefix="mahf-partitions-", dir=directory))
        self._cleanup = weakref.finalize(self, shutil.rmtree, self.directory, True)
        np.save(self.directory / "points.npy", points)
        # the diffusions' box: centre, max |p - centre| (from the extremes: no (N, 3) arrays)
        centre = points.mean(axis=0)
        self.box = (centre, float(max(np.abs(points.max(axis=0) - centre).max(),
                                      np.abs(points.min(axis=0) - centre).max())) or 1.0)
        del points
        self._version, self.length_scale, self.taken = 0, 1.0, 0
        self.growth, self.max_growths = GROWTH, MAX_GROWTHS
        self.extra: list[int] = []   # the cores of the extra partitions made, in vertices
        self._built: list[tuple[NDArray[np.int64], float]] = []   # each partition's core, margin
        self.rows = serves != "diffusion"
        t_max = float(t_max) if t_max else DEFAULT_T * self.h ** 2
        margin = self.paper_margin(t_max)
        if serves != "rows":
            # the diffusion's reach at the largest bound auto takes cotan for: rebuilt only
            # where the bound is above it (robust, or cotan asked for)
            reach = chebyshev_degree(np.array([t_max]), AUTO_COTAN_BOUND / self.h ** 2,
                                     DIFFUSION_ACCURACY) + 1
            margin = max(margin if self.rows else 0.0, self.diffusion_margin(reach))
        grown = 0
        while True:
            try:
                self._decide(kind, margin)
                break
            except ThinMarginError:
                margin, grown = margin * GROWTH, grown + 1
                if grown == MAX_GROWTHS:
                    raise RuntimeError("the partitions' figures disagree at every margin "
                                       "tried") from None
            except HomeLostError as lost:   # the set-up again, on the workers left
                self.homes.forget(lost.parts)
        release_freed_memory()   # the partitions' figures, received and reduced

    @property
    def points(self) -> NDArray[np.float64]:
        """The vertices ``(N, 3)``: a read-only map of the kernel's file (resident while it
        is used: the client holds no copy of them between a partition's writes)."""
        return np.load(self.directory / "points.npy", mmap_mode="r")

    # -- set-up: the whole mesh's figures, reduced from the partitions' --------------------

    def _decide(self, kind: str, margin: float) -> None:
        """The kind, medians, length scale, nodes, bound and partitions (raises
        ThinMarginError where the partitions' figures disagree)."""
        points = self.points
        scale = max(float(np.ptp(points, axis=0).max()), np.finfo(float).tiny)
        # cotan's own test of faces without area, a block of faces at a time
        degenerate = np.concatenate([
            face_areas(points, self.faces[start:start + BLOCK]) <= 1e-14 * scale ** 2
            for start in range(0, len(self.faces), BLOCK)])
        del points   # (mapped again where needed: not held while the nodes' figures arrive)
        if kind == "cotan" and degenerate.any():
            row = int(np.flatnonzero(degenerate)[0])
            raise ValueError(f"{int(degenerate.sum())} faces have zero area (first: face {row} "
                             f"= {self.faces[row].tolist()}); clean the mesh or use "
                             "kind='robust'")
        trials = ["cotan", "robust"] if kind == "auto" else [kind]
        if kind == "auto" and degenerate.any():
            trials = ["robust"]
        limit = AUTO_COTAN_BOUND / (self.h * self.h)
        homes = self.homes
        for trial in trials:
            self.kind = trial
            self.epsilon = whole_mollification(self.points, self.faces) if trial == "robust" \
                else None
            self.margins = [margin] * self.parts
            laplacians = [homes.submit(p, regions.read_region, self._write(core, margin, p),
                                       trial, self.epsilon)
                          for p, core in enumerate(self.cores)]
            first = homes.results((homes.submit(p, regions.laplacian_figures, future), p)
                                  for p, future in enumerate(laplacians))
            if any(f["incomplete"] for f in first):
                raise ThinMarginError("a core has vertices whose faces are not all in its "
                                      "partition")
            self.medians, positive, self.length_scale, self.soften = \
                regions.whole_medians(first)
            # no positive edge: nothing merges (as locally)
            self.merge_limit = self.stiffness_limit if positive else math.inf
            del first   # (its arrays are views of the messages' buffers)
            release_freed_memory()   # the edges' figures, before the nodes' arrive
            nodes = [homes.submit(p, regions.merge_nodes, future, self.medians,
                                  self.merge_limit, self.soften)
                     for p, future in enumerate(laplacians)]
            del laplacians
            figures = homes.results((homes.submit(p, regions.node_figures, future), p)
                                    for p, future in enumerate(nodes))
            self._assemble(figures)
            # what the bound needs of them (copied: a view would keep its message's buffer)
            figures = [{"owned": f["owned"].copy(), "gershgorin": f["gershgorin"],
                        "diagonal": f["diagonal"]} for f in figures]
            last = trial == trials[-1]
            if not last and max(f["diagonal"] for f in figures) > limit:
                continue
            release_freed_memory()   # the nodes' figures, reduced
            self.bound = self._lanczos(nodes, figures)
            if last or self.bound <= limit:
                break
        self._parts = [homes.submit(p, regions.make_part, future, self.figures())
                       for p, future in enumerate(nodes)]
        self._built = [(core, margin) for core in self.cores]

    def figures(self) -> dict[str, Any]:
        """The whole mesh's figures a partition's kernel is made with."""
        return {"kind": self.kind, "bound": self.bound, "length_scale": self.length_scale,
                "small_mass": self.small_mass, "tol": self.tol, "accuracy": self.accuracy,
                "cluster_size": self.cluster_size, "rows": self.rows}

    def _write(self, core: NDArray[np.int64], margin: float, index: int) -> str:
        """Partition ``index``'s file (:func:`.regions.write_region`), a new one."""
        path = str(self.directory / f"part{index}-{self.next_version()}.npz")
        regions.write_region(path, self.points, self.faces, self.valence, core, margin)
        return path

    def _assemble(self, figures: list[dict[str, Any]]) -> None:
        """The whole mesh's nodes from the partitions' owned ones (:func:`.nodeset.assemble`),
        and each partition's map of its nodes. The client keeps the nodes' keys, owners and
        each vertex's node; the masses give the smallest row peak (5th percentile) and are
        not kept, the centroids are written to the kernel's folder."""
        nodes = nodeset.assemble(figures, self.cores, self.n, self.index)
        self.keys, self.node_part, self.label = nodes.keys, nodes.node_part, nodes.label
        self.small_mass = float(np.percentile(nodes.node_mass, 5))
        self.area = float(nodes.node_mass.sum())   # the local kernel's sum, to the bit
        np.save(self.directory / "centroids.npy", nodes.centroids)
        del nodes
        self._maps = [nodeset.numbering(self.keys, f["keys"]) for f in figures]
        self._nnz = sum(f["nnz"] for f in figures)

    @property
    def centroids(self) -> NDArray[np.float64]:
        """The nodes' centroids ``(K, 3)``, in the order of their keys: a read-only map of
        the kernel's file (resident while it is used)."""
        return np.load(self.directory / "centroids.npy", mmap_mode="r")

    def local_nodes(self, part: int, nodes: NDArray[np.int64]) -> NDArray[np.int64] | None:
        """The whole mesh's ``nodes`` numbered as partition ``part``'s (None where one is not
        in it)."""
        order, ordered = self._maps[part]
        at = nodeset.find(ordered, nodes.astype(ordered.dtype))
        return order[at] if (ordered[at] == nodes).all() else None

    def held_nodes(self, part: int) -> NDArray[np.bool_]:
        """Whether partition ``part`` holds each of the whole mesh's nodes ``(K,)``."""
        held, ordered = np.zeros(len(self.keys), bool), self._maps[part][1]
        held[ordered[ordered >= 0]] = True
        return held

    def _lanczos(self, nodes: list[Any], figures: list[dict[str, Any]]) -> float:
        """The bound of the whole mesh's ``S`` (:func:`.expm.largest_eigenvalue`: the same
        start vector, keyed by the nodes' first vertices), its products by the partitions."""
        count = len(self.keys)
        # each partition's nodes as the whole mesh's (-1 where not one), for the products only
        canons = [nodeset.canonical(*pair) for pair in self._maps]

        def multiply(x: NDArray) -> NDArray:
            x = np.asarray(x, dtype=np.float64).ravel()
            futures = []
            for p, (future, canon) in enumerate(zip(nodes, canons, strict=True)):
                local = np.where(canon >= 0, x[np.maximum(canon, 0)], 0.0)
                futures.append((self.homes.submit(p, regions.product, future, local), p))
            y = np.empty(count)
            for canon, f, out in zip(canons, figures, self.homes.results(futures),
                                     strict=True):
                y[canon[f["owned"]]] = out
            return y

        operator = spla.LinearOperator((count, count), matvec=multiply, dtype=np.float64)
        start = np.random.default_rng(0).uniform(0.5, 1.5, self.n)[self.keys]
        return largest_eigenvalue(operator, start,
                                  gershgorin=max(f["gershgorin"] for f in figures))

    # -- the kernel's figures, as a HeatKernel gives them -----------------------------------
    halo = HeatKernel.halo
    support_radius = HeatKernel.support_radius
    column_accuracy = HeatKernel.column_accuracy
    degree = HeatKernel.degree
    choose_method = HeatKernel.choose_method
    diffusion_method = HeatKernel.diffusion_method

    @property
    def nnz(self) -> int:
        """Entries of the nodes' operator ``S``, as the partitions hold them (owned rows)."""
        return int(self._nnz)

    def paper_margin(self, t_max: float) -> float:
        """The margin the paper variant's patches need at ``t_max``: the halo grown once, a
        cluster's spread on either side and the untrusted border (a patch whose rows need
        more is computed on a partition of its own)."""
        return HALO_GROWTH * self.halo(t_max) + 12.0 * self.h

    def diffusion_margin(self, reach: int) -> float:
        """The margin a diffusion of ``reach`` hops needs: a hop an edge long (the 1.34M
        scan's margins held 1.35 hops an edge; a partition found shallower is rebuilt)."""
        return (reach + regions.BORDER + 2) * self.h

    # -- partitions rebuilt wider, and partitions of their own for work that left its own -
    def next_version(self) -> int:
        """A new number for a file or folder of the kernel's directory."""
        self._version += 1
        return self._version

    def part(self, index: int) -> Any:
        """The future of partition ``index``'s :class:`.regions.Part` (the cores' first,
        then any of :meth:`extra_part`'s)."""
        return self._parts[index]

    def rebuild(self, part: int, margin: float) -> None:
        """Partition ``part`` again, ``margin`` wide, on the figures already reduced."""
        self._build(part, self.cores[part], margin)

    def extra_part(self, vertices: NDArray[np.int64], margin: float) -> int:
        """A partition of its own for ``vertices`` (a patch's, which left its partition),
        ``margin`` wide; its index (dropped by :meth:`drop_parts`)."""
        index = len(self._parts)
        self.extra.append(len(vertices))
        self._parts.append(None)
        self._maps.append(None)
        self.margins.append(0.0)
        self._built.append((np.sort(vertices), margin))
        self._build(index, *self._built[index])
        return index

    def drop_parts(self, count: int) -> None:
        """Release the partitions after the first ``count``."""
        self.homes.forget(range(count, len(self._parts)))
        del self._parts[count:], self._maps[count:], self.margins[count:], self._built[count:]

    def recover(self, parts: list[int]) -> None:
        """Partitions ``parts``, whose home left (:class:`.placement.HomeLostError`), built again
        on the workers left, from their files."""
        self.homes.forget(parts)
        for index in parts:
            self._build(index, *self._built[index])

    def _build(self, index: int, core: NDArray[np.int64], margin: float) -> None:
        homes, path = self.homes, self._write(core, margin, index)
        while True:
            region = homes.submit(index, regions.read_region, path, self.kind, self.epsilon)
            nodes = homes.submit(index, regions.merge_nodes, region, self.medians,
                                 self.merge_limit, self.soften)
            try:
                keys = homes.result(homes.submit(index, regions.node_figures, nodes),
                                    index)["keys"]
                break
            except HomeLostError:
                homes.forget([index])
        self._maps[index] = nodeset.numbering(self.keys, keys)
        self._parts[index] = homes.submit(index, regions.make_part, nodes, self.figures())
        self.margins[index], self._built[index] = margin, (core, margin)

    def need_rows(self, t_max: float) -> None:
        """Partitions that serve kernel rows up to ``t_max``: with their k-d trees, and
        margins for the patches (:meth:`paper_margin`)."""
        margin = self.paper_margin(t_max)
        rebuild = not self.rows
        self.rows = True
        for part in range(self.parts):
            if rebuild or self.margins[part] < margin:
                self.rebuild(part, max(margin, self.margins[part]))

    def need_reach(self, reach: int) -> None:
        """Partitions whose margins hold a diffusion of ``reach`` hops
        (:meth:`diffusion_margin`)."""
        margin = self.diffusion_margin(reach)
        for part in range(self.parts):
            if self.margins[part] < margin:
                self.rebuild(part, margin)

    def paper(self, stacked: NDArray, times: NDArray, orders: list[int], normals: NDArray,
              reference: NDArray | None = None,
              progress: Callable[[int, int], None] | None = None
              ) -> tuple[NDArray, str, list[float]]:
        """The paper variant's responses ``(T, K, N, C)`` of ``stacked`` ``(N, C)`` in the
        frames of the unit ``normals`` and ``reference`` ``(N, 3)``
        (:func:`.frames.tangent_frames`, made by each partition for its own vertices), how
        the rows were computed, and the rows' mean support per time
        (:func:`.partitioned.paper`)."""
        return partitioned.paper(self, stacked, times, orders, normals, reference, progress)

    def laguerre(self, stacked: NDArray, times: NDArray, orders: list[int], normals: NDArray,
                 reference: NDArray | None = None) -> tuple[NDArray, str]:
        """The Laguerre variant's responses ``(T, K, N, C)`` in the frames of ``normals`` and
        ``reference``, and how they were diffused (:func:`.partitioned.laguerre`)."""
        return partitioned.laguerre(self, stacked, times, orders, normals, reference)

    def mexican_hat(self, signal: ArrayLike, times: ArrayLike, *,
                    progress: Callable[[int, int], None] | None = None) -> NDArray:
        """``t M^-1 L H_t u`` for every time, as :meth:`.heat.HeatKernel.mexican_hat`:
        ``(T,) + signal.shape``."""
        out = partitioned.mexican_hat(self, signal, as_times(times))
        if progress is not None:
            progress(1, 1)
        return out

    def close(self) -> None:
        """Release the partitions on the workers and remove their files."""
        self._parts = []
        self._cleanup()
