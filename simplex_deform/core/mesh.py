"""Mesh arrays: validation, triangulation, welding, areas and connectivity (DESIGN.md §1.1)."""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components as _components
from scipy.spatial import cKDTree

from .errors import EmptyMeshError, InvalidInputError

# A triangle is degenerate when twice its area is below this fraction of its longest edge squared.
DEGENERATE_RATIO = 1e-9


def as_vertices(vertices, name="vertices"):
    """Return vertices as a float64 (n, 3) array, checking shape and finiteness."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidInputError(f"{name} must be an (n, 3) array, got shape {v.shape}")
    if len(v) == 0:
        raise EmptyMeshError(f"{name} is empty: the mesh has no vertices")
    if not np.isfinite(v).all():
        bad = int(np.count_nonzero(~np.isfinite(v).all(axis=1)))
        raise InvalidInputError(f"{name}: {bad} of {len(v)} hold NaN or infinite coordinates; "
                                "fix the mesh")
    return v


def as_triangles(triangles, n_vertices):
    """Return triangles as an int64 (m, 3) array of valid, distinct vertex indices."""
    t = np.asarray(triangles)
    if t.ndim != 2 or t.shape[1] != 3:
        raise InvalidInputError(
            f"triangles must be an (m, 3) array, got shape {t.shape}; "
            "triangulate n-gons first (mesh.triangulate_polygons)"
        )
    if len(t) == 0:
        raise EmptyMeshError("the mesh has no faces")
    if not np.issubdtype(t.dtype, np.integer):
        raise InvalidInputError(f"triangles must hold integer indices, got {t.dtype}")
    t = t.astype(np.int64)
    if t.min() < 0 or t.max() >= n_vertices:
        bad = int(t.max()) if t.max() >= n_vertices else int(t.min())
        raise InvalidInputError(f"a triangle refers to vertex {bad}, outside 0..{n_vertices - 1}")
    return t


def triangulate_polygons(corner_vertices, loop_starts, loop_totals):
    """Fan-triangulate polygons given as Blender stores them (corner list, starts, sizes).

    Returns (triangles (m, 3), triangle_polygon (m,)): each triangle's source polygon index.
    """
    corners = np.asarray(corner_vertices, dtype=np.int64)
    starts = np.asarray(loop_starts, dtype=np.int64)
    totals = np.asarray(loop_totals, dtype=np.int64)
    if (totals < 3).any():
        count = int(np.count_nonzero(totals < 3))
        raise InvalidInputError(f"{count} faces have fewer than 3 corners")
    n_tris = totals - 2
    polygon = np.repeat(np.arange(len(starts)), n_tris)
    # k-th triangle of a polygon: corners (0, k+1, k+2) of that polygon.
    first = np.cumsum(n_tris) - n_tris
    k = np.arange(len(polygon)) - first[polygon]
    base = starts[polygon]
    tris = np.stack([corners[base], corners[base + k + 1], corners[base + k + 2]], axis=1)
    return tris, polygon


def polygons_to_arrays(polygons):
    """(corner_vertices, loop_starts, loop_totals) from a list of vertex-index sequences."""
    totals = np.array([len(p) for p in polygons], dtype=np.int64)
    starts = np.cumsum(totals) - totals
    corners = np.fromiter((i for p in polygons for i in p), dtype=np.int64, count=int(totals.sum()))
    return corners, starts, totals


def weld(vertices, tolerance):
    """Merge vertices closer than `tolerance` (e.g. split at UV seams by an importer).

    Returns (welded_vertices, vertex_to_welded): welded_vertices[vertex_to_welded] ~ vertices.
    """
    v = as_vertices(vertices, "the mesh's vertices")  # a NaN made cKDTree raise ValueError
    pairs = cKDTree(v).query_pairs(tolerance, output_type="ndarray")
    n = len(v)
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count, labels = _components(graph, directed=False)
    # Number the groups in order of first appearance, so an unwelded mesh maps to itself.
    first = np.full(count, n, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n))
    order = np.argsort(first)
    relabel = np.empty(count, dtype=np.int64)
    relabel[order] = np.arange(count)
    index = relabel[labels]
    welded = v[first[order]]
    return welded, index


def triangle_normals(vertices, triangles):
    """Unnormalised normals n = (u2-u1) x (u3-u2): |n| is twice the area (DESIGN.md §1.1)."""
    u = vertices[triangles]
    return np.cross(u[:, 1] - u[:, 0], u[:, 2] - u[:, 1])


def triangle_areas(vertices, triangles):
    return 0.5 * np.linalg.norm(triangle_normals(vertices, triangles), axis=1)


def degenerate_triangles(vertices, triangles, twice_area=None):
    """Boolean mask of zero-area (or needle) triangles, scale-free. twice_area: the norms of
    the triangles' normals (triangle_normals), if already computed."""
    u0, u1, u2 = (vertices[triangles[:, k]] for k in range(3))
    e0, e1, e2 = u1 - u0, u2 - u1, u0 - u2
    longest2 = np.maximum(np.maximum((e0**2).sum(axis=1), (e1**2).sum(axis=1)),
                          (e2**2).sum(axis=1))
    if twice_area is None:
        twice_area = np.linalg.norm(np.cross(e0, e1), axis=1)
    return ~(twice_area > DEGENERATE_RATIO * longest2)


def owner_range(group, owner, count):
    """(lo, hi) per group 0..count-1: the smallest and the largest owner among its members
    (lo > hi where it has none; lo == hi where one owner has them all)."""
    lo = np.full(count, np.iinfo(np.int64).max)
    hi = np.full(count, np.iinfo(np.int64).min)
    np.minimum.at(lo, group, owner)
    np.maximum.at(hi, group, owner)
    return lo, hi


def vertex_adjacency(n_vertices, triangles):
    """Symmetric sparse (n, n) adjacency of the mesh edges (1 where an edge exists)."""
    i = triangles[:, [0, 1, 2, 1, 2, 0]].ravel()
    j = triangles[:, [1, 2, 0, 0, 1, 2]].ravel()
    a = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(n_vertices, n_vertices)).tocsr()
    a.data[:] = 1.0
    return a


def connected_components(n_vertices, triangles):
    """(count, label per vertex) of the mesh's edge-connected parts; loose vertices are parts."""
    # Each edge once, one direction: csgraph treats it as undirected, and labels follow the
    # lowest vertex of each part, so this matches the symmetric adjacency (half the entries).
    tris = np.asarray(triangles, dtype=np.int64)
    i, j = tris.ravel(), tris[:, [1, 2, 0]].ravel()
    graph = sp.csr_matrix((np.ones(len(i), dtype=np.int8), (i, j)), shape=(n_vertices,) * 2)
    return _components(graph, directed=False)


def bounding_diagonal(vertices):
    return float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))


def is_planar_xy(vertices, tolerance=1e-6):
    """True when all vertices lie in one plane z = const (the 2D mode, DESIGN.md §1.1)."""
    size = bounding_diagonal(vertices)
    z = vertices[:, 2]
    return bool(size > 0 and (z.max() - z.min()) <= tolerance * size)


def edge_face_pairs(triangles):
    """(e, 2) pairs of triangles sharing an edge (manifold interior edges only)."""
    m = len(triangles)
    edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    face = np.repeat(np.arange(m), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    edges, face = edges[order], face[order]
    same = (edges[1:] == edges[:-1]).all(axis=1)
    # Keep edges shared by exactly two faces.
    start = np.nonzero(same)[0]
    single = np.ones(len(start), bool)
    if len(start) > 1:
        single &= ~np.isin(start, start + 1) & ~np.isin(start + 1, start)
    start = start[single]
    return np.stack([face[start], face[start + 1]], axis=1)


# A decimated copy's edges worth rotating (sliver_edges): measured on the procedural hand and
# the held-out dense meshes (README, Solve Vertices).
SLIVER_ANGLE = 120.0  # a triangle with a wider angle is a sliver
SLIVER_MAX_FOLD = 10.0  # degrees between the two faces of an edge that may rotate


def sliver_edges(vertices, triangles, label):
    """(k, 2) the vertices of the edges worth rotating toward better triangles: an edge of a
    sliver (a triangle with an angle wider than SLIVER_ANGLE) between two triangles of one
    label (one owner's region, label (m,)) whose normals lie within SLIVER_MAX_FOLD of each
    other, so that the rotation keeps the surface and the owners. Well shaped triangles are
    left as they are: rotating every edge inside a label moved the procedural hand split flat
    (whose copy lies in its facets' planes) from 0.20% to 2.5% of its size off solving every
    vertex."""
    triangles, label = np.asarray(triangles), np.asarray(label)
    p = np.asarray(vertices, np.float64)[triangles]
    widest = np.full(len(triangles), np.inf)  # the cosine of each triangle's widest angle
    for k in range(3):
        u, v = p[:, (k + 1) % 3] - p[:, k], p[:, (k + 2) % 3] - p[:, k]
        cosine = (u * v).sum(axis=1) / np.maximum(
            np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-300)
        np.minimum(widest, cosine, out=widest)
    sliver = widest < np.cos(np.radians(SLIVER_ANGLE))
    a, b = edge_face_pairs(triangles).T
    normal = triangle_normals(vertices, triangles)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    flat = (normal[a] * normal[b]).sum(axis=1) >= np.cos(np.radians(SLIVER_MAX_FOLD))
    take = (sliver[a] | sliver[b]) & (label[a] == label[b]) & flat
    a, b = triangles[a[take]], triangles[b[take]]
    shared = (a[:, :, None] == b[:, None, :]).any(axis=2)  # two of a's corners
    return a[shared].reshape(-1, 2)
