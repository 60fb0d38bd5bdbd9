"""Which bone owns each face (DESIGN.md §1.4): control domains, the crossing penalty, the δ rule,
the geodesic fallback, and the merging of stray islands.

Counting mesh crossings needs ray casts; core does not cast rays itself: the caller passes
`crossings(origins, ends) -> counts`, the number of times each straight segment crosses the mesh
surface (the Blender layer implements it with mathutils.bvhtree).
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from .errors import InvalidInputError, OwnershipError
from .mesh import triangulate_polygons

DEFAULT_DELTA_FACTOR = 2.0  # δ = factor × median face-to-skeleton distance (choice, measured)
CANDIDATES = 4  # bones per face tried in order of distance before the geodesic rule
SEED_SLACK = 1.05  # geodesic seeds: vertices within this factor of a joint's nearest distance
CHUNK = 8192  # faces per block of the (faces × bones) distance computation


@dataclass
class SegmentationReport:
    delta: float = 0.0
    by_distance: int = 0  # faces assigned by the penalised distance
    by_geodesic: int = 0  # faces assigned by the geodesic rule
    penalised: int = 0  # faces whose nearest bone was rejected for a crossing
    by_clear_line: int = 0  # faces beyond δ given to the nearest bone reached without crossing
    merged_islands: int = 0
    locked: int = 0


def face_centroids_and_areas(vertices, triangles, triangle_face, n_faces):
    """Area-weighted centroid and area of every face from its triangles."""
    u = vertices[triangles]
    area = 0.5 * np.linalg.norm(np.cross(u[:, 1] - u[:, 0], u[:, 2] - u[:, 0]), axis=1)
    face_area = np.bincount(triangle_face, weights=area, minlength=n_faces)
    weighted = u.mean(axis=1) * area[:, None]
    centroid = np.stack([np.bincount(triangle_face, weights=weighted[:, k], minlength=n_faces)
                         for k in range(3)], axis=1)
    plain = np.stack([np.bincount(triangle_face, weights=u.mean(axis=1)[:, k], minlength=n_faces)
                      for k in range(3)], axis=1) / np.maximum(
        np.bincount(triangle_face, minlength=n_faces), 1)[:, None]
    ok = face_area > 0
    centroid[ok] /= face_area[ok, None]
    centroid[~ok] = plain[~ok]
    return centroid, face_area


def _block_distances(points, heads, tails, head_free, tail_free, active):
    """(k, B) distance to each segment, and inf outside its control domain; and the clipped
    parameter of the nearest point."""
    axis = tails - heads
    rel = points[:, None, :] - heads[None]
    s = (rel * axis[None]).sum(axis=2) / (axis * axis).sum(axis=1)[None]
    s_clip = np.clip(s, 0.0, 1.0)
    dist = np.linalg.norm(rel - s_clip[..., None] * axis[None], axis=2)
    inside = ((s >= 0) | head_free[None]) & ((s <= 1) | tail_free[None]) & active[None]
    return np.where(inside, dist, np.inf), np.where(active[None], dist, np.inf), s_clip


def _nearest_candidates(points, skeleton, head_free, tail_free, active, k):
    """Per point the k bones of smallest effective distance: (bones, d_eff, s) each (m, k),
    and the plain distance to the nearest active segment (m,)."""
    m = len(points)
    k = min(k, skeleton.count)
    bones = np.zeros((m, k), dtype=np.int64)
    d_eff = np.zeros((m, k))
    s_out = np.zeros((m, k))
    nearest = np.zeros(m)
    for a in range(0, m, CHUNK):
        b = min(m, a + CHUNK)
        dist, plain, s = _block_distances(points[a:b], skeleton.heads, skeleton.tails,
                                          head_free, tail_free, active)
        idx = np.argpartition(dist, k - 1, axis=1)[:, :k] if k < dist.shape[1] else \
            np.tile(np.arange(k), (len(dist), 1))
        idx = np.take_along_axis(idx, np.argsort(np.take_along_axis(dist, idx, axis=1), axis=1),
                                 axis=1)
        bones[a:b] = idx
        d_eff[a:b] = np.take_along_axis(dist, idx, axis=1)
        s_out[a:b] = np.take_along_axis(s, idx, axis=1)
        nearest[a:b] = plain.min(axis=1)
    return bones, d_eff, s_out, nearest


def face_adjacency(corners, starts, totals, n_faces):
    """(faces × faces) sparse adjacency through shared edges."""
    nxt = np.arange(len(corners)) + 1
    face_of_corner = np.repeat(np.arange(n_faces), totals)
    last = starts + totals - 1
    nxt[last] = starts
    a, b = corners, corners[nxt]
    key = np.minimum(a, b) * (int(corners.max()) + 1) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    key, face = key[order], face_of_corner[order]
    same = np.nonzero(key[1:] == key[:-1])[0]
    pairs = np.stack([face[same], face[same + 1]], axis=1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    adj = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                        shape=(n_faces, n_faces))
    return (adj + adj.T).tocsr()


def _geodesic_owner(vertices, triangles, triangle_face, faces, centroids, skeleton, active):
    """Owner of `faces` by the shortest path along the mesh to each bone's two joints."""
    bones = np.nonzero(active)[0]
    joints = np.concatenate([skeleton.heads[bones], skeleton.tails[bones]])
    joint_bone = np.concatenate([bones, bones])
    # Seeds: the vertices (nearly) nearest each joint, e.g. a whole ring around a limb's joint.
    tree = cKDTree(vertices)
    nearest = tree.query(joints)[0]
    seeds = tree.query_ball_point(joints, nearest * SEED_SLACK + 1e-12)
    sources = np.concatenate([np.asarray(s_, dtype=np.int64) for s_ in seeds])
    seed_joint = np.repeat(np.arange(len(joints)), [len(s_) for s_ in seeds])
    joint_bone = joint_bone[seed_joint]
    unique_sources, source_of_joint = np.unique(sources, return_inverse=True)
    i = triangles[:, [0, 1, 2]].ravel()
    j = triangles[:, [1, 2, 0]].ravel()
    length = np.linalg.norm(vertices[i] - vertices[j], axis=1)
    graph = sp.coo_matrix((length, (i, j)), shape=(len(vertices),) * 2).tocsr()
    dist, _, nearest_source = dijkstra(graph, directed=False, indices=unique_sources,
                                       min_only=True, return_predecessors=True)
    # Each face: its triangles' vertices, the one with the smallest path length wins.
    wanted = np.isin(triangle_face, faces)
    tri, tri_face = triangles[wanted], triangle_face[wanted]
    score = dist[tri] + np.linalg.norm(vertices[tri] - centroids[tri_face][:, None], axis=2)
    best_corner = np.argmin(score, axis=1)
    best_vertex = tri[np.arange(len(tri)), best_corner]
    best_score = score[np.arange(len(tri)), best_corner]
    order = np.lexsort((best_score, tri_face))
    first = np.ones(len(order), bool)
    first[1:] = tri_face[order][1:] != tri_face[order][:-1]
    face_vertex = np.full(len(centroids), -1, dtype=np.int64)
    face_vertex[tri_face[order][first]] = best_vertex[order][first]
    # Bones meeting at each source joint, padded: the face goes to the nearest of them.
    pairs = np.unique(np.stack([source_of_joint.reshape(-1), joint_bone], axis=1), axis=0)
    start = np.searchsorted(pairs[:, 0], np.arange(len(unique_sources)))
    slot = np.arange(len(pairs)) - start[pairs[:, 0]]
    table = np.full((len(unique_sources), int(slot.max()) + 1), -1, dtype=np.int64)
    table[pairs[:, 0], slot] = pairs[:, 1]
    owner = np.full(len(faces), -1, dtype=np.int64)
    v = face_vertex[faces]
    reached = (v >= 0) & (nearest_source[np.maximum(v, 0)] >= 0)
    src_index = np.searchsorted(unique_sources, nearest_source[v[reached]])
    cand = table[src_index]  # (r, width)
    c = centroids[faces[reached]][:, None, :]
    h = skeleton.heads[np.maximum(cand, 0)]
    ax = skeleton.tails[np.maximum(cand, 0)] - h
    t = np.clip(((c - h) * ax).sum(axis=2) / (ax * ax).sum(axis=2), 0.0, 1.0)
    d = np.linalg.norm(c - h - t[..., None] * ax, axis=2)
    d[cand < 0] = np.inf
    owner[reached] = cand[np.arange(len(cand)), np.argmin(d, axis=1)]
    return owner


def _penalised(points, skeleton, bones, d_eff, s, crossings, delta, todo):
    """Evaluate the candidate bones in order of distance: the smallest d + n δ (n = surface
    crossings on the way to the bone), and the nearest candidate reached with no crossing."""
    m = len(points)
    best = np.full(m, np.inf)
    owner = np.full(m, -1, dtype=np.int64)
    clear = np.full(m, np.inf)
    clear_owner = np.full(m, -1, dtype=np.int64)
    n_first = 0
    for r in range(bones.shape[1]):
        # Stop once a face is settled: penalised below δ, or clear of the surface.
        trial = todo & np.isfinite(d_eff[:, r]) & (d_eff[:, r] < np.minimum(best, clear))
        trial &= ~(best < delta)
        if not trial.any():
            break
        b = bones[trial, r]
        ends = skeleton.heads[b] + s[trial, r, None] * (skeleton.tails[b] - skeleton.heads[b])
        n = np.asarray(crossings(points[trial], ends), dtype=np.int64)
        if r == 0:
            n_first = int(np.count_nonzero(n))
        idx = np.nonzero(trial)[0]
        pen = d_eff[trial, r] + n * delta
        better = pen < best[idx]
        best[idx[better]] = pen[better]
        owner[idx[better]] = b[better]
        free = (n == 0) & (d_eff[trial, r] < clear[idx])
        clear[idx[free]] = d_eff[trial, r][free]
        clear_owner[idx[free]] = b[free]
    return best, owner, clear, clear_owner, n_first


def _owner_components(owner, adjacency):
    """Connected regions of same-owner faces: (count, region per face, owner per region)."""
    coo = adjacency.tocoo()
    same = owner[coo.row] == owner[coo.col]
    graph = sp.coo_matrix((np.ones(int(same.sum())), (coo.row[same], coo.col[same])),
                          shape=adjacency.shape)
    n_comp, comp = connected_components(graph, directed=False)
    comp_owner = np.full(n_comp, -1, dtype=np.int64)
    comp_owner[comp] = owner
    return n_comp, comp, comp_owner


def merge_islands(owner, adjacency, areas, locked, max_rounds=10):
    """Reassign each bone's faces cut off from its largest region to the owner around them.
    Returns (owner, number of islands merged)."""
    owner = owner.copy()
    merged = 0
    coo = adjacency.tocoo()
    for _ in range(max_rounds):
        n_comp, comp, comp_owner = _owner_components(owner, adjacency)
        comp_area = np.bincount(comp, weights=areas, minlength=n_comp)
        # The main region of each bone: its component of largest area.
        order = np.lexsort((-comp_area, comp_owner))
        main = np.zeros(n_comp, bool)
        first = np.ones(n_comp, bool)
        first[1:] = comp_owner[order][1:] != comp_owner[order][:-1]
        main[order[first]] = True
        stray = ~main[comp] & ~locked & (owner >= 0)
        if not stray.any():
            break
        # Votes of the neighbouring faces' owners across each stray island's boundary.
        across = stray[coo.row] & (comp[coo.row] != comp[coo.col])
        votes = sp.coo_matrix(
            (np.ones(int(across.sum())), (comp[coo.row[across]], owner[coo.col[across]] + 1)),
            shape=(n_comp, int(owner.max()) + 2),
        ).tocsr()
        changed = False
        stray_comps = np.unique(comp[stray])
        for c in stray_comps:
            row = votes.getrow(c)
            if row.nnz == 0:
                continue
            new = int(row.indices[np.argmax(row.data)]) - 1
            faces = (comp == c) & ~locked
            if new != comp_owner[c]:
                owner[faces] = new
                merged += 1
                changed = True
        if not changed:
            break
    return owner, merged


def count_islands(owner, adjacency, n_bones):
    """Connected regions per bone (faces joined through shared edges)."""
    _, _, comp_owner = _owner_components(owner, adjacency)
    return np.bincount(comp_owner[comp_owner >= 0], minlength=n_bones)


def segment(vertices, polygons, skeleton, *, crossings, active=None, head_free=None,
            tail_free=None, delta=None, locked=None, locked_owner=None, merge=True,
            progress=None):
    """Owner bone per face (DESIGN.md §1.4). Returns (owner (faces,), SegmentationReport).

    vertices (n, 3) welded rest positions; polygons (corners, loop_starts, loop_totals);
    skeleton the bone segments (skeleton.skeleton_from_joints for imported rigs); active (B,)
    bones that may own faces; head_free / tail_free (B,) ends where the control domain is open
    (default: heads without an active parent, tails without an active child); delta the penalty
    and threshold length (None: DEFAULT_DELTA_FACTOR × the median face-to-skeleton
    distance); locked (faces,) faces that keep locked_owner;
    merge: merge stray islands (off only for inspection).
    """
    say = progress or (lambda fraction, text: None)
    corners, starts, totals = (np.asarray(a, dtype=np.int64) for a in polygons)
    n_faces = len(starts)
    if n_faces == 0:
        raise InvalidInputError("the mesh has no faces to segment")
    b_count = skeleton.count
    active = np.ones(b_count, bool) if active is None else np.asarray(active, bool)
    if not active.any():
        raise OwnershipError("no bone may own faces: the armature needs deform bones")
    parents = skeleton.parents
    has_child = np.zeros(b_count, bool)
    has_child[parents[(parents >= 0) & active]] = True
    if head_free is None:  # no active parent: the domain is open behind the head
        head_free = (parents < 0) | ~active[np.maximum(parents, 0)]
    head_free = np.asarray(head_free, bool)
    tail_free = ~has_child if tail_free is None else np.asarray(tail_free, bool)
    locked = np.zeros(n_faces, bool) if locked is None else np.asarray(locked, bool)
    report = SegmentationReport(locked=int(locked.sum()))

    tris, tri_face = triangulate_polygons(corners, starts, totals)
    centroids, areas = face_centroids_and_areas(vertices, tris, tri_face, n_faces)
    if delta is not None and (not np.isfinite(delta) or delta <= 0):
        raise InvalidInputError(f"delta must be a positive length, got {delta}")
    say(0.1, "distances")
    bones, d_eff, s, nearest = _nearest_candidates(centroids, skeleton, head_free, tail_free,
                                                   active, CANDIDATES)
    if delta is None:
        delta = DEFAULT_DELTA_FACTOR * float(np.median(nearest))
    report.delta = float(delta)
    todo = ~locked
    say(0.3, "crossings")
    best, owner, clear, clear_owner, n_first = _penalised(centroids, skeleton, bones, d_eff, s,
                                                          crossings, delta, todo)
    report.penalised = n_first
    by_distance = todo & (best < delta)
    # Beyond δ: the nearest bone reached without crossing the surface, first among the control
    # domains, then among all bones (choice, measured: bench --segmentation); else geodesic.
    by_clear = todo & ~by_distance & np.isfinite(clear)
    owner[by_clear] = clear_owner[by_clear]
    rest = np.nonzero(todo & ~by_distance & ~by_clear)[0]
    report.by_clear_line = int(by_clear.sum())
    report.by_distance = int(by_distance.sum())
    say(0.6, "geodesic")
    if len(rest):
        owner[rest] = _geodesic_owner(vertices, tris, tri_face, rest, centroids, skeleton,
                                      active)
        report.by_geodesic = len(rest)
    if locked.any():
        owner[locked] = np.asarray(locked_owner)[locked]
    say(0.8, "islands")
    adjacency = face_adjacency(corners, starts, totals, n_faces)
    if merge:
        owner, report.merged_islands = merge_islands(owner, adjacency, areas, locked)
    say(1.0, "segmented")
    return owner, report
