"""Which bone owns each face (DESIGN.md §1.4): bones inside the mesh, bounded control domains,
the crossing penalty, the δ rule, the reach limit, the geodesic fallback, loose pieces owned whole
(§1.5), and the merging of stray islands.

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
from .mesh import connected_components as vertex_components
from .mesh import triangulate_polygons
from .skeleton import Skeleton

DEFAULT_DELTA_FACTOR = 2.0  # δ = factor × median face-to-skeleton distance (choice, measured)
CANDIDATES = 4  # bones per face tried in order of distance before the geodesic rule
FREE_REACH = 1.0  # an open end of a control domain reaches this many bone lengths (choice)
SAMPLES = 9  # points per bone for the inside test
# Ray directions of the inside test (parity, majority vote): off the axes, so that no ray runs
# along the faces of an axis-aligned mesh.
_DIRECTIONS = np.array([[1, .31, .17], [-1, -.23, .29], [.19, 1, -.27], [-.33, -1, .11],
                        [.21, -.14, 1], [-.12, .27, -1], [.58, .55, .6]], float)
SEED_SLACK = 1.05  # geodesic seeds: vertices within this factor of a joint's nearest distance
CHUNK = 8192  # faces per block of the (faces × bones) distance computation


@dataclass
class SegmentationReport:
    delta: float = 0.0
    by_distance: int = 0  # faces assigned by the penalised distance
    by_geodesic: int = 0  # faces assigned by the geodesic rule
    penalised: int = 0  # faces whose nearest bone was rejected for a crossing
    by_clear_line: int = 0  # faces beyond δ given to the best in-domain bone within reach
    by_fallback: int = 0  # faces beyond δ outside every domain: the domain fallback
    merged_islands: int = 0
    locked: int = 0
    beyond_reach: int = 0  # faces whose nearest in-domain bone was far beyond a nearer one
    outside_bones: int = 0  # bones in the air (head outside, most of the length): own nothing
    clipped_bones: int = 0  # bones partly outside: only their inside part counts
    pieces: int = 0  # connected pieces of the welded mesh
    whole_pieces: int = 0  # pieces owned as a whole by one bone (DESIGN.md §1.5)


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
    """(k, B) distance to each segment, and inf outside its control domain (an open end reaches
    FREE_REACH bone lengths, DESIGN.md §1.4); the plain distance (inf for inactive bones); and
    the clipped parameter of the nearest point."""
    axis = tails - heads
    rel = points[:, None, :] - heads[None]
    s = (rel * axis[None]).sum(axis=2) / (axis * axis).sum(axis=1)[None]
    s_clip = np.clip(s, 0.0, 1.0)
    dist = np.linalg.norm(rel - s_clip[..., None] * axis[None], axis=2)
    low = np.where(head_free, -FREE_REACH, 0.0)[None]
    high = np.where(tail_free, 1.0 + FREE_REACH, 1.0)[None]
    inside = (s >= low) & (s <= high) & active[None]
    return np.where(inside, dist, np.inf), np.where(active[None], dist, np.inf), s_clip


def _top(dist, s, k):
    """The k smallest columns of dist per row, sorted: (bones, distances, parameters)."""
    idx = np.argpartition(dist, k - 1, axis=1)[:, :k] if k < dist.shape[1] else \
        np.tile(np.arange(k), (len(dist), 1))
    idx = np.take_along_axis(idx, np.argsort(np.take_along_axis(dist, idx, axis=1), axis=1),
                             axis=1)
    return idx, np.take_along_axis(dist, idx, axis=1), np.take_along_axis(s, idx, axis=1)


def _nearest_candidates(points, skeleton, head_free, tail_free, active, k, base=None):
    """Per point the k bones of smallest effective distance (bones, d_eff, s) each (m, k), the
    k nearest bones by plain distance (bones, d, s), and the plain distance to the nearest
    active segment among the first `base` (all by default) (m,)."""
    m = len(points)
    k = min(k, skeleton.count)
    dom = [np.zeros((m, k), dtype=np.int64), np.zeros((m, k)), np.zeros((m, k))]
    near = [np.zeros((m, k), dtype=np.int64), np.zeros((m, k)), np.zeros((m, k))]
    nearest = np.zeros(m)
    for a in range(0, m, CHUNK):
        b = min(m, a + CHUNK)
        dist, plain, s = _block_distances(points[a:b], skeleton.heads, skeleton.tails,
                                          head_free, tail_free, active)
        for out, part in ((dom, _top(dist, s, k)), (near, _top(plain, s, k))):
            for o, p in zip(out, part, strict=True):
                o[a:b] = p
        nearest[a:b] = plain[:, :base].min(axis=1)
    return dom, near, nearest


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
    raw = ((c - h) * ax).sum(axis=2) / (ax * ax).sum(axis=2)
    t = np.clip(raw, 0.0, 1.0)
    d = np.linalg.norm(c - h - t[..., None] * ax, axis=2)
    # Ties at a shared joint: the bone whose domain the face is nearest to entering.
    d += 1e-3 * np.abs(raw - t) * np.linalg.norm(ax, axis=2)
    d[cand < 0] = np.inf
    owner[reached] = cand[np.arange(len(cand)), np.argmin(d, axis=1)]
    return owner


def _penalised(points, skeleton, bones, d_eff, s, crossings, delta, todo):
    """The paper's rule (DESIGN.md §1.4): in-domain candidates nearer than δ in order of
    distance, the smallest d + n δ (n = surface crossings on the way to the bone)."""
    m = len(points)
    best = np.full(m, np.inf)
    owner = np.full(m, -1, dtype=np.int64)
    n_first = 0
    for r in range(bones.shape[1]):
        # Only a candidate nearer than δ and than the best so far can still win.
        trial = todo & (d_eff[:, r] < np.minimum(best, delta))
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
    return best, owner, n_first


def _in_domain(points, bones, skeleton, head_free, tail_free):
    """(m, k) how far each point lies beyond each given bone's control domain along the bone
    (a length; 0 inside the domain)."""
    h = skeleton.heads[bones]
    axis = skeleton.tails[bones] - h
    s = ((points[:, None] - h) * axis).sum(axis=2) / (axis * axis).sum(axis=2)
    low = np.where(head_free[bones], -FREE_REACH, 0.0)
    high = np.where(tail_free[bones], 1.0 + FREE_REACH, 1.0)
    return (np.maximum(low - s, 0) + np.maximum(s - high, 0)) * np.linalg.norm(axis, axis=2)


def _reach(points, skeleton, dom, near, crossings, delta, head_free, tail_free):
    """Beyond δ (DESIGN.md §1.4, choice): a bone may own a face only within reach, d + n δ no
    more than δ above the smallest d + n δ over the nearest bones (in a domain or not), so a
    face never goes to a bone far beyond a nearer one it reaches without crossing the surface.
    Returns the in-domain bone of smallest d + n δ when no other does better (-1: none), the
    admissible bones
    (m, c) (-1 padded), the bone of smallest d + n δ, and whether the nearest in-domain bone
    was out of reach."""
    m = len(points)
    cand = np.concatenate([dom[0], near[0]], axis=1)
    dom_finite = np.concatenate([np.isfinite(dom[1]), np.ones_like(near[1], bool)], axis=1)
    order = np.lexsort((~dom_finite, cand), axis=1)  # drop repeated bones, finite ones first
    cand = np.take_along_axis(cand, order, axis=1)
    dom_finite = np.take_along_axis(dom_finite, order, axis=1)
    repeat = np.zeros(cand.shape, bool)
    repeat[:, 1:] = cand[:, 1:] == cand[:, :-1]
    h = skeleton.heads[cand]
    axis = skeleton.tails[cand] - h
    t = np.clip(((points[:, None] - h) * axis).sum(axis=2) / (axis * axis).sum(axis=2), 0, 1)
    ends = h + t[..., None] * axis
    d = np.linalg.norm(points[:, None] - ends, axis=2)
    d[repeat | ~dom_finite] = np.inf
    order = np.argsort(d, axis=1)
    cand, d = np.take_along_axis(cand, order, axis=1), np.take_along_axis(d, order, axis=1)
    ends = np.take_along_axis(ends, order[..., None], axis=1)
    beyond = _in_domain(points, cand, skeleton, head_free, tail_free)
    inside = (beyond == 0) & np.isfinite(d)
    score = np.full(d.shape, np.inf)
    reach = np.full(m, np.inf)
    for r in range(d.shape[1]):
        trial = np.isfinite(d[:, r]) & (d[:, r] <= reach)
        if not trial.any():
            break
        n = np.asarray(crossings(points[trial], ends[trial, r]), dtype=np.int64)
        score[trial, r] = d[trial, r] + n * delta
        reach[trial] = np.minimum(reach[trial], score[trial, r] + delta)
    ok = score <= reach[:, None]
    rows = np.arange(m)
    # An in-domain bone wins only when no bone outside its domain does better (that face lies
    # beyond a joint: the geodesic rule decides).
    top = score.min(axis=1)
    in_score = np.where(ok & inside, score, np.inf)
    pick = np.argmin(in_score, axis=1)
    dom_owner = np.where(np.isfinite(in_score[rows, pick]) & (in_score[rows, pick] <= top),
                         cand[rows, pick], -1)
    first_in = np.argmax(inside, axis=1)
    out_of_reach = inside.any(axis=1) & ~ok[rows, first_in]
    # Out of every domain (beyond a joint): the admissible bone whose domain the face is
    # nearest to entering, with its distance (d + n δ + the length beyond the domain).
    best_owner = cand[rows, np.argmin(np.where(ok, score + beyond, np.inf), axis=1)]
    return dom_owner, np.where(ok, cand, -1), best_owner, out_of_reach


def _inside_points(points, crossings, far, directions):
    """Whether each point lies inside the mesh: odd crossings to a far point (majority vote),
    or every ray meets the surface (a point inside two overlapping pieces crosses an even
    number of times)."""
    votes = np.zeros(len(points), dtype=np.int64)
    enclosed = np.ones(len(points), bool)
    for u in directions:
        n = np.asarray(crossings(points, points + far * u), dtype=np.int64)
        votes += n % 2
        enclosed &= n > 0
    return (2 * votes > len(directions)) | enclosed


def bone_inside(skeleton, crossings, vertices, active):
    """Which part of each active bone lies inside the mesh (_inside_points along
    _DIRECTIONS): (inside (B, SAMPLES) bool at t = j / (SAMPLES - 1), the sample
    points (B, SAMPLES, 3), lo (B,), hi (B,)): the inside part runs from parameter lo to hi,
    its ends found by bisection between samples (lo = hi = 0: wholly outside)."""
    t = np.linspace(0.0, 1.0, SAMPLES)
    axis = skeleton.tails - skeleton.heads
    pts = skeleton.heads[:, None] + t[None, :, None] * axis[:, None]
    inside = np.zeros((skeleton.count, SAMPLES), bool)
    which = np.nonzero(active)[0]
    span = np.ptp(np.vstack([vertices, pts[which].reshape(-1, 3)]), axis=0)
    far = 4.0 * max(float(np.linalg.norm(span)), 1e-12)
    directions = _DIRECTIONS / np.linalg.norm(_DIRECTIONS, axis=1, keepdims=True)
    inside[which] = _inside_points(pts[which].reshape(-1, 3), crossings, far,
                                   directions).reshape(len(which), SAMPLES)
    any_in = inside.any(axis=1)
    first = np.argmax(inside, axis=1)
    last = SAMPLES - 1 - np.argmax(inside[:, ::-1], axis=1)
    lo, hi = t[first], t[last]
    step = 1.0 / (SAMPLES - 1)
    # Bisect the inside part's ends between an outside and an inside sample.
    ends = [(np.nonzero(any_in & (first > 0))[0], lo, -1.0),
            (np.nonzero(any_in & (last < SAMPLES - 1))[0], hi, 1.0)]
    for bones, value, side in ends:
        if not len(bones):
            continue
        a = value[bones].copy()  # inside
        b = a + side * step  # outside
        for _ in range(4):
            mid = 0.5 * (a + b)
            hit = _inside_points(skeleton.heads[bones] + mid[:, None] * axis[bones], crossings,
                                 far, directions)
            a = np.where(hit, mid, a)
            b = np.where(hit, b, mid)
        value[bones] = 0.5 * (a + b)
    lo[~any_in] = hi[~any_in] = 0.0
    return inside, pts, lo, hi


def branch_segments(skeleton, active, tolerance=1e-3):
    """Extra segments of branching bones (DESIGN.md §1.4, choice): a bone with several active
    children reaches the joints of all of them (a pelvis the hips of its legs and the base of
    its spine, a chest its shoulders, a palm its fingers' roots), not only the one its segment
    points at. For each child whose head is apart from the bone's head and tail: a segment from
    the nearest point of the bone's segment to that head (the shortest way from the bone to the
    joint). Returns (heads, tails, the bone each belongs to). tolerance is relative to the
    skeleton size."""
    size = max(float(np.linalg.norm(np.ptp(np.vstack([skeleton.heads, skeleton.tails]),
                                           axis=0))), 1e-12)
    tol = tolerance * size
    kids = np.nonzero((skeleton.parents >= 0) & active)[0]
    par = skeleton.parents[kids]
    kids, par = kids[active[par]], par[active[par]]
    several = np.bincount(par, minlength=skeleton.count)[par] >= 2
    joint = skeleton.heads[kids]
    h = skeleton.heads[par]
    axis = skeleton.tails[par] - h
    t = np.clip(((joint - h) * axis).sum(axis=1) / (axis * axis).sum(axis=1), 0.0, 1.0)
    start = h + t[:, None] * axis
    keep = (several & (np.linalg.norm(joint - h, axis=1) > tol)
            & (np.linalg.norm(joint - skeleton.tails[par], axis=1) > tol)
            & (np.linalg.norm(joint - start, axis=1) > tol))
    return start[keep], joint[keep], par[keep]


def _clip_to_inside(skeleton, lo, hi):
    """The part of each bone between parameters lo and hi (whole bones unchanged)."""
    axis = skeleton.tails - skeleton.heads
    cut_lo, cut_hi = lo > 0, hi < 1
    keep = hi > lo
    heads = np.where((cut_lo & keep)[:, None], skeleton.heads + lo[:, None] * axis,
                     skeleton.heads)
    tails = np.where((cut_hi & keep)[:, None], skeleton.heads + hi[:, None] * axis,
                     skeleton.tails)
    return Skeleton(heads, tails, skeleton.parents), int(np.count_nonzero(
        keep & (cut_lo | cut_hi)))


def face_pieces(vertices, triangles, triangle_face, n_faces):
    """Connected piece of every face (vertex-connected parts of the welded mesh) and count."""
    _, label = vertex_components(len(vertices), triangles)
    piece = np.zeros(n_faces, dtype=np.int64)
    piece[triangle_face] = label[triangles[:, 0]]
    used, piece = np.unique(piece, return_inverse=True)  # loose vertices are no pieces
    return piece.reshape(-1), len(used)


NEIGHBOURS = 16  # vertices looked at around a point to find the piece containing it


def _containing_piece(points, vertices, triangles, vertex_piece, n_pieces):
    """The piece each (inside) point lies in: among the pieces of its nearest vertices, those
    it is behind (against the outward vertex normal of the piece's nearest vertex), the deepest;
    else the piece of the nearest vertex."""
    u = vertices[triangles]
    face_n = np.cross(u[:, 1] - u[:, 0], u[:, 2] - u[:, 0])
    tri_piece = vertex_piece[triangles[:, 0]]
    # Outward: flip a piece whose signed volume is negative (inward-wound triangles).
    volume = np.bincount(tri_piece, weights=(face_n * u[:, 0]).sum(axis=1), minlength=n_pieces)
    face_n *= np.where(volume[tri_piece] < 0, -1.0, 1.0)[:, None]
    normal = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normal, triangles[:, k], face_n)
    k = min(NEIGHBOURS, len(vertices))
    dist, idx = cKDTree(vertices).query(points, k=k)
    dist, idx = dist.reshape(len(points), k), idx.reshape(len(points), k)
    pc = vertex_piece[idx]
    first = np.ones(pc.shape, bool)  # the nearest vertex of each piece (columns are sorted)
    for j in range(1, k):
        first[:, j] = ~(pc[:, :j] == pc[:, j:j + 1]).any(axis=1)
    behind = ((points[:, None] - vertices[idx]) * normal[idx]).sum(axis=2) < 0
    depth = np.where(first & behind, dist, -1.0)
    pick = np.argmax(depth, axis=1)
    rows = np.arange(len(points))
    return np.where(depth[rows, pick] >= 0, pc[rows, pick], pc[:, 0])


def _whole_pieces(piece, n_pieces, inside, points, vertices, triangles, triangle_face,
                  centroids, areas, skeleton, active):
    """Owner of each piece owned as a whole (-1: a skin, segmented per face). DESIGN.md §1.5:
    a piece holds a bone when most of the bone's inside part is nearest to it; a piece holding
    two or more bones is a skin spanning their joint. Any other piece (a finger segment, a joint
    ball, an eye) goes whole to the bone it holds, else to the bone nearest over the whole piece
    (area-weighted mean distance of its faces to the bone segment)."""
    vertex_piece = np.zeros(len(vertices), dtype=np.int64)
    vertex_piece[triangles.ravel()] = piece[np.repeat(triangle_face, 3)]
    b_idx, j_idx = np.nonzero(inside)
    in_piece = np.zeros((n_pieces, skeleton.count))
    if len(b_idx):
        where = _containing_piece(points[b_idx, j_idx], vertices, triangles, vertex_piece,
                                  n_pieces)
        np.add.at(in_piece, (where, b_idx), 1.0)
    total = inside.sum(axis=1)
    held = in_piece * 2 > np.maximum(total, 1)[None]
    n_held = held.sum(axis=1)
    owner = np.full(n_pieces, -1, dtype=np.int64)
    one = n_held == 1
    owner[one] = np.argmax(held[one], axis=1)
    rest = np.nonzero(n_held == 0)[0]
    if len(rest):
        faces = np.nonzero(np.isin(piece, rest))[0]
        mean = np.zeros((n_pieces, skeleton.count))
        for a in range(0, len(faces), CHUNK):
            f = faces[a:a + CHUNK]
            _, plain, _ = _block_distances(centroids[f], skeleton.heads, skeleton.tails,
                                           np.zeros(skeleton.count, bool),
                                           np.zeros(skeleton.count, bool), active)
            np.add.at(mean, piece[f], areas[f, None] * np.where(np.isfinite(plain), plain, 1e300))
        owner[rest] = np.argmin(mean[rest], axis=1)
    return owner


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


def related_bones(parents):
    """(B, B) bool: bone j is b's parent, a child or a sibling (not b itself)."""
    parents = np.asarray(parents, dtype=np.int64)
    count = len(parents)
    rel = np.zeros((count, count), bool)
    kids = np.nonzero(parents >= 0)[0]
    rel[kids, parents[kids]] = rel[parents[kids], kids] = True
    same = (parents[:, None] == parents[None, :]) & (parents[:, None] >= 0)
    np.fill_diagonal(same, False)
    return rel | same


def merge_islands(owner, adjacency, areas, locked, max_rounds=10, pieces=None, parents=None):
    """Reassign each bone's faces cut off from its largest region (within each piece, when
    `pieces` is given: a bone may own several loose pieces) to the owner around them. With
    `parents` (DESIGN.md §1.4, choice): among the owners around an island, a bone related to the
    island's own bone (its parent, a child or a sibling) goes before any other, however short
    its border: the island's faces were nearest to that bone, so its limb is right; the longest
    border decides among the related ones (or among all, when none is related).
    Returns (owner, number of islands merged)."""
    owner = owner.copy()
    rel = None if parents is None else related_bones(parents)
    merged = 0
    coo = adjacency.tocoo()
    pieces = np.zeros(len(owner), dtype=np.int64) if pieces is None else np.asarray(pieces)
    for _ in range(max_rounds):
        n_comp, comp, comp_owner = _owner_components(owner, adjacency)
        comp_area = np.bincount(comp, weights=areas, minlength=n_comp)
        comp_piece = np.zeros(n_comp, dtype=np.int64)
        comp_piece[comp] = pieces
        # The main region of each bone in each piece: its component of largest area.
        key = comp_owner * (int(pieces.max()) + 1) + comp_piece
        order = np.lexsort((-comp_area, key))
        main = np.zeros(n_comp, bool)
        first = np.ones(n_comp, bool)
        first[1:] = key[order][1:] != key[order][:-1]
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
            score = row.data.astype(float)
            if rel is not None and comp_owner[c] >= 0:
                cand = row.indices - 1
                near = np.where(cand >= 0, rel[comp_owner[c], np.maximum(cand, 0)], False)
                score = score + near * (score.sum() + 1.0)
            new = int(row.indices[np.argmax(score)]) - 1
            faces = (comp == c) & ~locked
            if new != comp_owner[c]:
                owner[faces] = new
                merged += 1
                changed = True
        if not changed:
            break
    return owner, merged


def count_islands(owner, adjacency, n_bones, pieces=None):
    """Connected regions per bone (faces joined through shared edges). With `pieces`, the
    regions beyond one per piece the bone owns faces in (the stray islands)."""
    _, _, comp_owner = _owner_components(owner, adjacency)
    regions = np.bincount(comp_owner[comp_owner >= 0], minlength=n_bones)
    if pieces is None:
        return regions
    pairs = np.unique(np.stack([owner, np.asarray(pieces)], axis=1)[owner >= 0], axis=0)
    return regions - np.bincount(pairs[:, 0], minlength=n_bones) + (regions > 0)


def segment(vertices, polygons, skeleton, *, crossings, active=None, head_free=None,
            tail_free=None, delta=None, locked=None, locked_owner=None, merge=True,
            progress=None, inside_only=True, whole_pieces=True, fallback="domain",
            branches=True):
    """Owner bone per face (DESIGN.md §1.4). Returns (owner (faces,), SegmentationReport).

    vertices (n, 3) welded rest positions; polygons (corners, loop_starts, loop_totals);
    skeleton the bone segments (skeleton.skeleton_from_joints for imported rigs); active (B,)
    bones that may own faces; head_free / tail_free (B,) ends where the control domain is open
    (default: heads without an active parent, tails without an active child; an open end reaches
    FREE_REACH bone lengths); delta the penalty and threshold length (None: DEFAULT_DELTA_FACTOR
    × the median face-to-skeleton distance); locked (faces,) faces that keep locked_owner;
    merge: merge stray islands (off only for inspection); inside_only: a bone whose head lies
    outside the mesh and most of its length too owns nothing, the others count by their inside
    part (skipped when no bone is inside: a flat or open mesh); whole_pieces: loose pieces
    owned as a whole (DESIGN.md §1.5); fallback, for a face beyond δ outside every domain within
    reach: "domain", the bone whose domain it is nearest to entering (d + n δ + the length beyond
    the domain), or "geodesic", the paper's shortest path to the joints (kept when in reach);
    branches: branching bones also reach their other children's joints (branch_segments).
    """
    if fallback not in ("domain", "geodesic"):
        raise InvalidInputError(f"fallback must be 'domain' or 'geodesic', got {fallback!r}")
    say = progress or (lambda fraction, text: None)
    corners, starts, totals = (np.asarray(a, dtype=np.int64) for a in polygons)
    n_faces = len(starts)
    if n_faces == 0:
        raise InvalidInputError("the mesh has no faces to segment")
    b_count = skeleton.count
    active = np.ones(b_count, bool) if active is None else np.asarray(active, bool).copy()
    if not active.any():
        raise OwnershipError("no bone may own faces: the armature needs deform bones")
    if delta is not None and (not np.isfinite(delta) or delta <= 0):
        raise InvalidInputError(f"delta must be a positive length, got {delta}")
    locked = np.zeros(n_faces, bool) if locked is None else np.asarray(locked, bool)
    report = SegmentationReport(locked=int(locked.sum()))
    tris, tri_face = triangulate_polygons(corners, starts, totals)
    centroids, areas = face_centroids_and_areas(vertices, tris, tri_face, n_faces)

    # The skeleton lies inside the shape (the paper's premise): a bone mostly in the air (a root
    # at the floor, a control bone, another body part's bone) owns nothing; a partly outside
    # bone counts by its inside part.
    say(0.05, "bones inside")
    inside, samples, lo, hi = bone_inside(skeleton, crossings, vertices, active)
    if inside_only and inside[active].any():
        # A bone counts when its head (the joint the rig places) is inside, or else most of
        # its length (choice: a majority, like the pieces' rule below).
        mostly = inside[:, 0] | (hi - lo >= 0.5)
        mostly |= ~(active & mostly).any()  # none would be left: keep them all
        report.outside_bones = int(np.count_nonzero(active & ~mostly))
        active &= mostly
        skeleton, report.clipped_bones = _clip_to_inside(skeleton, lo, hi)
    parents = skeleton.parents
    has_child = np.zeros(b_count, bool)
    has_child[parents[(parents >= 0) & active]] = True
    if head_free is None:  # no active parent: the domain is open behind the head
        head_free = (parents < 0) | ~active[np.maximum(parents, 0)]
    head_free = np.asarray(head_free, bool)
    tail_free = ~has_child if tail_free is None else np.asarray(tail_free, bool)
    # Branching bones reach every child's joint (branch_segments): the distances below run over
    # the bones' segments and these, whose ends are joints (closed), and map back to the bones.
    bone_of = np.arange(b_count)
    bones_skeleton, bones_active = skeleton, active
    if branches:
        extra_heads, extra_tails, extra_bone = branch_segments(skeleton, active)
        if len(extra_bone):
            skeleton = Skeleton(np.vstack([skeleton.heads, extra_heads]),
                                np.vstack([skeleton.tails, extra_tails]),
                                np.concatenate([parents, parents[extra_bone]]))
            bone_of = np.concatenate([bone_of, extra_bone])
            active = np.concatenate([active, np.ones(len(extra_bone), bool)])
            closed = np.zeros(len(extra_bone), bool)
            head_free = np.concatenate([head_free, closed])
            tail_free = np.concatenate([tail_free, closed])

    say(0.1, "distances")
    dom, near, nearest = _nearest_candidates(centroids, skeleton, head_free, tail_free,
                                             active, CANDIDATES, base=b_count)
    if delta is None:
        delta = DEFAULT_DELTA_FACTOR * float(np.median(nearest))
    report.delta = float(delta)
    todo = ~locked
    say(0.3, "crossings")
    best, owner, report.penalised = _penalised(centroids, skeleton, *dom, crossings, delta,
                                               todo)
    by_distance = todo & (best < delta)
    report.by_distance = int(by_distance.sum())
    # Beyond δ: the in-domain bone of smallest d + n δ within reach; else the fallback (choice,
    # measured without weights, bench --segmentation: "domain" against "geodesic", Fox gross
    # 0.84% against 1.31%, RiggedFigure agreement 0.680 against 0.623).
    beyond = np.nonzero(todo & ~by_distance)[0]
    if len(beyond):
        dom_owner, allowed, best_owner, out = _reach(
            centroids[beyond], skeleton, [x[beyond] for x in dom], [x[beyond] for x in near],
            crossings, delta, head_free, tail_free)
        report.beyond_reach = int(out.sum())
        clear = dom_owner >= 0
        owner[beyond[clear]] = dom_owner[clear]
        report.by_clear_line = int(clear.sum())
        rest = np.nonzero(~clear)[0]
        owner[beyond[rest]] = best_owner[rest]
        report.by_fallback = len(rest)
        if len(rest) and fallback == "geodesic":
            say(0.6, "geodesic")
            geo = _geodesic_owner(vertices, tris, tri_face, beyond[rest], centroids, skeleton,
                                  active)
            ok = (allowed[rest] == geo[:, None]).any(axis=1) & (geo >= 0)
            owner[beyond[rest]] = np.where(ok, geo, best_owner[rest])
            report.by_geodesic = int(ok.sum())
            report.by_fallback -= report.by_geodesic
    owner = np.where(owner >= 0, bone_of[np.maximum(owner, 0)], owner)
    skeleton, active = bones_skeleton, bones_active
    if locked.any():
        owner[locked] = np.asarray(locked_owner)[locked]

    say(0.7, "pieces")
    piece, report.pieces = face_pieces(vertices, tris, tri_face, n_faces)
    if whole_pieces and report.pieces > 1:
        whole = _whole_pieces(piece, report.pieces, inside & active[:, None], samples,
                              vertices, tris, tri_face, centroids, areas, skeleton, active)
        # A piece with locked faces: its other faces follow its locked faces' main owner.
        if locked.any():
            lp = np.zeros((report.pieces, b_count))
            np.add.at(lp, (piece[locked], owner[locked]), areas[locked] + 1e-300)
            has = lp.max(axis=1) > 0
            whole[has & (whole >= 0)] = np.argmax(lp[has & (whole >= 0)], axis=1)
        rigid = (whole[piece] >= 0) & ~locked
        owner[rigid] = whole[piece][rigid]
        report.whole_pieces = int(np.count_nonzero(whole >= 0))
    say(0.8, "islands")
    adjacency = face_adjacency(corners, starts, totals, n_faces)
    if merge:
        owner, report.merged_islands = merge_islands(owner, adjacency, areas, locked,
                                                     pieces=piece, parents=skeleton.parents)
    say(1.0, "segmented")
    return owner, report
