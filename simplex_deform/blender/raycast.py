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
        for i in np.nonzero(lengths > 2 * eps)[0]:
            direction = Vector(vectors[i] / lengths[i])
            start = Vector(origins[i]) + eps * direction
            remaining = lengths[i] - eps
            while remaining > 0 and counts[i] < MAX_CROSSINGS:
                hit = tree.ray_cast(start, direction, remaining)[0]
                if hit is None:
                    break
                counts[i] += 1
                step = (hit - start).length + eps
                start = hit + eps * direction
                remaining -= step
        return counts

    return crossings
