"""Which heat kernel a run uses: one process's (:class:`.heat.HeatKernel`, its patches over
local processes or a Dask cluster's workers, the context replicated) or, for a mesh on a Dask
cluster, one partitioned over the workers (:class:`.partitions.PartitionedKernel`)."""

from __future__ import annotations

from typing import Any

from numpy.typing import ArrayLike, NDArray

from mahf.choices import DEFAULT_TOL

from .geometry import checked_vertices
from .heat import HeatKernel
from .intrinsic import NonManifoldError
from .parallel import is_client
from .partitions import MIN_VERTICES, PartitionedKernel


def partitions_fit(points: NDArray, faces: ArrayLike | None, workers: Any, kind: str,
                   method: str, operator: Any = None) -> bool:
    """Whether a kernel on ``workers`` is partitioned: a Dask client's, for a mesh of
    :data:`MIN_VERTICES` or more whose Laplacian is found here (``auto``, ``cotan`` or
    ``robust``, no operator given) and rows not asked of the dense oracle."""
    return (is_client(workers) and faces is not None and operator is None
            and len(points) >= MIN_VERTICES and kind in ("auto", "cotan", "robust")
            and method != "exact")


def make_kernel(vertices: ArrayLike, faces: ArrayLike | None, *, workers: Any = None,
                kind: str = "auto", method: str = "auto", tol: float = DEFAULT_TOL,
                operator: Any = None, rows: bool = True, normals: ArrayLike | None = None,
                t_max: float | None = None, serves: str = "rows", **options: Any
                ) -> HeatKernel | PartitionedKernel:
    """The heat kernel of a run on ``workers``: partitioned over a Dask cluster where
    :func:`partitions_fit` (``t_max``, ``serves`` and ``options``: ``accuracy``,
    ``stiffness_limit``, ``cluster_size``, ``parts``, ``directory``, see
    :class:`PartitionedKernel`), else a :class:`.heat.HeatKernel` (``rows`` and
    ``normals`` are its; also where the partitions would need the robust Laplacian of a
    mesh with edges of more than two faces)."""
    points = checked_vertices(vertices)   # checked, not copied: each kernel keeps its copy
    if partitions_fit(points, faces, workers, kind, method, operator):
        try:
            return PartitionedKernel(points, faces, client=workers, kind=kind, method=method,
                                     tol=tol, t_max=t_max, serves=serves, **options)
        except NonManifoldError:
            pass   # robust on edges of three faces or more: the replicated kernel
    options.pop("parts", None)
    options.pop("directory", None)
    return HeatKernel(points, faces, kind=kind, method=method, tol=tol, operator=operator,
                      workers=workers, rows=rows, normals=normals, **options)
