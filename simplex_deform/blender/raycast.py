"""Counting mesh crossings of straight segments with mathutils.bvhtree, for segmentation's
penalty (DESIGN.md §1.4). This is the one place core's segmentation meets a ray caster."""

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

MAX_CROSSINGS = 16


def crossing_counter(vertices, triangles):
    """A `crossings(origins, ends) -> counts` function over the given triangle mesh."""
    tree = BVHTree.FromPolygons(vertices.tolist(), triangles.tolist(), epsilon=0.0)
    eps = 1e-4 * float(np.linalg.norm(np.ptp(vertices, axis=0)))

    def crossings(origins, ends):
        counts = np.zeros(len(origins), dtype=np.int64)
        vectors = ends - origins
        lengths = np.linalg.norm(vectors, axis=1)
        todo = np.nonzero(lengths > 2 * eps)[0]
        directions = (vectors[todo] / lengths[todo, None]).tolist()
        starts = (origins[todo] + eps * vectors[todo] / lengths[todo, None]).tolist()
        remaining_all = (lengths[todo] - eps).tolist()
        cast = tree.ray_cast
        for i, d, o, remaining in zip(todo.tolist(), directions, starts, remaining_all,
                                      strict=True):
            hit = cast(o, d, remaining)[0]
            if hit is None:
                continue
            direction = Vector(d)
            start = Vector(o)
            n = 0
            while hit is not None and n < MAX_CROSSINGS:
                n += 1
                remaining -= (hit - start).length + eps
                start = hit + eps * direction
                if remaining <= 0:
                    break
                hit = cast(start, direction, remaining)[0]
            counts[i] = n
        return counts

    return crossings


def self_intersections(vertices, triangles):
    """Pairs of triangles of one surface that intersect, not counting neighbours that share a
    vertex (DESIGN.md §3, BVHTree.overlap)."""
    tree = BVHTree.FromPolygons(vertices.tolist(), triangles.tolist(), epsilon=0.0)
    pairs = np.array(tree.overlap(tree), dtype=np.int64).reshape(-1, 2)
    pairs = pairs[pairs[:, 0] < pairs[:, 1]]
    if not len(pairs):
        return 0
    a, b = triangles[pairs[:, 0]], triangles[pairs[:, 1]]
    shared = (a[:, :, None] == b[:, None, :]).any(axis=(1, 2))
    return int(np.count_nonzero(~shared))
