"""The whole mesh's merged nodes on a partitioned kernel's client, assembled from what each
partition reports of the nodes it owns (:func:`.regions.node_figures`), checked, and each
partition's nodes numbered as the whole mesh's.

Every index array is of the client's index type (4 bytes where the vertex ids fit), and so
are the temporaries: on the 1.34M scan they were the client's set-up peak.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .regions import BORDER, in_order


class ThinMarginError(Exception):
    """A partition's margin is too thin for what it was asked (its core incomplete, its
    nodes not the whole mesh's, its work beyond it)."""


@dataclass(frozen=True)
class NodeSet:
    """The whole mesh's nodes, in the order of their keys (each node's smallest vertex).

    Attributes
    ----------
    keys : (K,) int, sorted; centroids : (K, 3) float; node_mass : (K,) float
    node_part : (K,) int, the partition owning each node
    label : (N,) int, each vertex's node
    """

    keys: NDArray[np.integer]
    centroids: NDArray[np.float64]
    node_mass: NDArray[np.float64]
    node_part: NDArray[np.integer]
    label: NDArray[np.integer]


def find(keys: NDArray[np.integer], wanted: NDArray[np.integer]) -> NDArray[np.integer]:
    """Where ``wanted`` (of ``keys``' type: neither is widened) are or would be in the sorted
    ``keys``, clipped to the last."""
    at = np.searchsorted(keys, wanted)
    return np.minimum(at, len(keys) - 1, out=at).astype(keys.dtype)


def assemble(figures: list[dict[str, Any]], cores: list[NDArray], n: int,
             index: type) -> NodeSet:
    """The nodes the partitions own (``figures``, one per partition, whose ``cores`` are
    theirs), checked: raises :class:`ThinMarginError` where an owned node lies near its
    partition's edge, two partitions own one node, or a vertex's node (reported by its
    core's partition) does not hold as many vertices as the node's owner says."""
    if min(f["depth"] for f in figures) < BORDER:
        raise ThinMarginError("an owned node lies too near its partition's edge")
    keys = np.concatenate([f["keys"][f["owned"]].astype(index) for f in figures])
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    if (np.diff(keys) == 0).any():
        raise ThinMarginError("two partitions own the same node")
    rank = np.empty(len(order), index)
    rank[order] = np.arange(len(order), dtype=index)
    del order
    centroids = in_order(rank, [f["centroid"] for f in figures])
    node_mass = in_order(rank, [f["mass"] for f in figures])
    members = in_order(rank, [f["members"] for f in figures])
    node_part = in_order(rank, [np.full(len(f["mass"]), p, index)
                                for p, f in enumerate(figures)])
    del rank
    vertex_key = np.empty(n, index)
    for core, f in zip(cores, figures, strict=True):
        vertex_key[core] = f["core_keys"]
    label = find(keys, vertex_key)
    if (keys[label] != vertex_key).any() or \
            (np.bincount(label, minlength=len(keys)) != members).any():
        raise ThinMarginError("the partitions disagree on which vertices a node holds")
    return NodeSet(keys, centroids, node_mass, node_part, label)


def numbering(keys: NDArray[np.integer], part_keys: NDArray[np.integer]
              ) -> tuple[NDArray, NDArray]:
    """A partition's nodes (``part_keys``) as the whole mesh's, sorted (-1 first, for those
    that are not the whole mesh's), and the order that sorts them (the partition's own
    numbers): both of ``keys``' type. A cluster's nodes are found in the sorted ones in time
    of the cluster's size (gathering them in their sorted order, or widening them, on each
    call cost 3.8 ms a cluster of 64 on a partition of 450k nodes)."""
    part_keys = part_keys.astype(keys.dtype)
    at = find(keys, part_keys)
    canon = np.where(keys[at] == part_keys, at, -1).astype(keys.dtype)
    del at, part_keys
    order = np.argsort(canon, kind="stable").astype(keys.dtype)
    return order, canon[order]


def canonical(order: NDArray[np.integer], ordered: NDArray[np.integer]) -> NDArray:
    """The whole mesh's number of each of a partition's nodes (-1 where it is not one of
    them), in the partition's order: :func:`numbering`'s, unsorted."""
    canon = np.empty_like(ordered)
    canon[order] = ordered
    return canon
