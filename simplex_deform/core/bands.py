"""Joint bands set by the limb (DESIGN.md §1.2, "The band's width is set by the limb").

A joint is a pair (a, c): bone c and its *effective parent* a, the nearest ancestor owning faces
of the same connected piece (a bone owning nothing there is skipped, §1.5). The band of a joint
is measured on the surface, from the boundary between a's and c's regions (the vertices touching
faces of both), as a geodesic distance g along the mesh edges; its half-width is
`scale * r`, r the median distance of the boundary from the nearer of the joint's two bones
(the limb's local radius).
A point at signed surface distance g (c's side positive), shifted by the boundary's offset δ
past the joint's plane along the limb, gets the joint's blend parameter h = profile((g + δ)/w):
1/2 at the joint's plane, a smoothstep to 0 or 1 on each side, flat at the band's edges. Each
band face also carries its bend lever (`bend_lever`) for the bend stretch (targets.py). As g runs
over the surface, a band wider than a short bone spills into the bones beyond it, and at a
branching joint a face is reached only by the boundaries it sits near. A band holds only the
joint's own bones' faces: c's and its descendants', a's and its ancestors', and c's siblings'.
A parent's face in the bands of several of its children takes a share of each, in proportion
to its h (`sibling_shares`).
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from .skeleton import segment_distance
from .system import CORNERS


@dataclass(frozen=True)
class Joints:
    """Joints between bones of one piece: effective parent, child, rest pivot (child's head)."""

    parent: np.ndarray  # (J,)
    child: np.ndarray  # (J,)
    head_joint: np.ndarray  # (faces,) the joint (effective parent, owner) of each face, -1 none

    @property
    def count(self):
        return len(self.child)


def ancestor_matrix(parents):
    """(B, B) bool: [b, a] True where a is b or an ancestor of b."""
    n = len(parents)
    anc = np.eye(n, dtype=bool)
    up = np.arange(n)
    for _ in range(n):
        up = np.where(up >= 0, parents[np.maximum(up, 0)], -1)
        ok = up >= 0
        if not ok.any():
            break
        anc[np.nonzero(ok)[0], up[ok]] = True
    return anc


def face_joints(parents, owner, piece):
    """Joints (effective parent, child) of every piece and each face's head joint."""
    n_bones = len(parents)
    owned = owner >= 0
    keys = np.unique(piece[owned] * n_bones + owner[owned])
    keyset = set(keys.tolist())
    eff = np.full(len(keys), -1, dtype=np.int64)
    for i, key in enumerate(keys.tolist()):  # one per (piece, bone) pair, not per vertex
        p, b = divmod(key, n_bones)
        a = parents[b]
        while a >= 0 and p * n_bones + a not in keyset:
            a = parents[a]
        eff[i] = a
    has = eff >= 0
    pairs = np.unique(np.stack([eff[has], keys[has] % n_bones], axis=1), axis=0)
    pairs = pairs.reshape(-1, 2)
    joint_of_key = np.full(len(keys), -1, dtype=np.int64)
    if len(pairs):
        code = eff[has] * n_bones + keys[has] % n_bones
        joint_of_key[has] = np.searchsorted(pairs[:, 0] * n_bones + pairs[:, 1], code)
    head = np.full(len(owner), -1, dtype=np.int64)
    head[owned] = joint_of_key[np.searchsorted(keys, piece[owned] * n_bones + owner[owned])]
    return Joints(pairs[:, 0].copy(), pairs[:, 1].copy(), head)


def surface_graph(vertices, triangles):
    """Symmetric sparse edge-length graph of the mesh (each edge once each way)."""
    n = len(vertices)
    a, b = triangles[:, [0, 1, 2]].ravel(), triangles[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b).astype(np.int64), np.maximum(a, b).astype(np.int64)
    key = np.unique(lo * n + hi)  # one integer per edge: 25x faster than rows
    lo, hi = key // n, key % n
    w = np.linalg.norm(vertices[lo] - vertices[hi], axis=1)
    w = np.maximum(w, 1e-12)  # a zero-length edge would vanish from the sparse graph
    # Both directions at once (no transpose and sum of two matrices).
    return sp.csr_matrix((np.concatenate([w, w]), (np.concatenate([lo, hi]),
                                                     np.concatenate([hi, lo]))), shape=(n, n))


REACH = 1.0  # a band's half-width is at most this fraction of either side's reach


def profile(u):
    """h of a signed band coordinate u in (-1, 1), c's side positive: 1/2 at u = 0 (the
    joint's plane), a smoothstep to 0 or 1 on each side. (Measured on the tube, 135° bend,
    band 2 radii: this keeps 0.47 of the smallest face's area; one smoothstep across the whole
    band, steepest in the middle, keeps 0.15. With the bend stretch, a linear h folded
    RiggedSimple at 135° (17 against 0) and one smoothstep folded the quadruped's ankles.)"""
    return 0.5 + 0.5 * np.sign(u) * smoothstep(np.abs(u))


def profile_slope(u):
    """dh/du of `profile`."""
    au = np.minimum(np.abs(u), 1.0)
    return 3.0 * au * (1.0 - au)


def smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class BandSamples:
    """(point, joint, h) triples: the points inside each joint's band and their blend
    parameter; plus each joint's radius and half-width (0 where the regions do not touch)."""

    point: np.ndarray
    joint: np.ndarray
    h: np.ndarray
    radius: np.ndarray  # (J,)
    width: np.ndarray  # (J,)
    h_face: np.ndarray  # the mean h of the point's face (the map's translation, see targets)
    bend: np.ndarray = None  # (samples, 4): the face's dh/du and its lever m/w (bend_lever)


def groups(key, count):
    """Members of each group 0..count-1 of integer keys (ascending within a group; keys
    outside 0..count-1 belong to none), from one stable sort: a radix sort where the keys fit
    16 bits (6x faster than on int64). A loop over joints or groups then takes its members
    without scanning every key again."""
    key = np.asarray(key)
    small = len(key) and -2**15 <= key.min() and key.max() < 2**15
    order = np.argsort(key.astype(np.int16) if small else key, kind="stable")
    bounds = np.searchsorted(key[order], np.arange(count + 1))
    return [order[bounds[g]:bounds[g + 1]] for g in range(count)]


def limb_bands(vertices, triangles, owner, piece, skeleton, joints, scale, blend_map="face",
               centroids=None, distance=None):
    """The surface band of every joint (module docstring). The samples are the faces' corners:
    point 3 f + k is corner k of face f (as targets.build_drivers numbers them). blend_map
    (see targets.TargetSettings): "face" gives every corner its face's mean h, "joint" each
    point its own h, "bone" its own h and a pivot on its owner's side (hf 0 or 1).
    centroids (faces, 3): the faces' centroids, if known. Each joint's work is on its own
    faces (grouped once by owner and head joint) and its surface distances stop past the
    band (`dijkstra`'s limit). distance: where the surface distances are measured instead of
    along this mesh's edges, a function of the vertices returning one of (sources, limit)
    (proxy.FinerSurface: a decimated copy's bands measured on the mesh it was made from)."""
    n = len(vertices)
    graph = surface_graph(vertices, triangles)
    if distance is None:
        def measure(sources, limit):
            return dijkstra(graph, directed=True, indices=sources, min_only=True, limit=limit)
    else:
        measure = distance(vertices)
    component = None  # the graph's connected parts, when a limited distance needs them
    anc = ancestor_matrix(skeleton.parents)
    n_bones = len(skeleton.parents)
    by_owner = groups(owner, n_bones)
    by_head = groups(joints.head_joint, joints.count)
    in_pieces = np.zeros(int(piece.max(initial=0)) + 1, bool)
    radius = np.zeros(joints.count)
    width = np.zeros(joints.count)
    out_p, out_j, out_h, out_hf, out_bend = [], [], [], [], []
    if centroids is None:
        centroids = vertices[triangles].mean(axis=1)
    for j, (a, c) in enumerate(zip(joints.parent, joints.child, strict=True)):
        faces_c = by_head[j]
        pieces = np.unique(piece[faces_c])
        in_pieces[:] = False
        in_pieces[pieces] = True
        faces_a = by_owner[a][in_pieces[piece[by_owner[a]]]]
        mark_a = np.zeros(n, bool)
        mark_a[triangles[faces_a].ravel()] = True
        mark_c = np.zeros(n, bool)
        mark_c[triangles[faces_c].ravel()] = True
        boundary = np.nonzero(mark_a & mark_c)[0]
        if len(boundary) == 0:
            continue  # the two regions do not touch: nothing to blend across
        # The limb's thickness where the regions meet: the boundary's distance from the
        # nearer of the two bones (a joint sunk inside a body, a tail's or a leg's root,
        # does not make the band as wide as the body).
        near = np.minimum(
            segment_distance(vertices[boundary], skeleton.heads[c], skeleton.tails[c]),
            segment_distance(vertices[boundary], skeleton.heads[a], skeleton.tails[a]))
        radius[j] = np.median(near)
        w = scale * radius[j]
        if w <= 0:
            continue
        # Signed surface coordinate: c's side positive, shifted so that 0 is the joint's
        # plane (owners from weights often reach past it: RiggedSimple's boundary lies 0.8
        # of a band past its joint, and a band centred on the boundary bends the limb there:
        # 3 radii, 90°: its end 9.0% of the size off the bone, 3.4% centred on the joint).
        d = limb_direction(skeleton, np.array([a]), np.array([c]))[0]
        shift = float(np.median((vertices[boundary] - skeleton.heads[c]) @ d))
        # Distances past `limit` do not matter: there |g ± shift| >= w, so a corner's h is
        # 0 or 1 either way, and a side reaching that far does not cap the band (below).
        limit = (1.0 + 1e-6) * (w / REACH + abs(shift))
        dist = measure(boundary, limit)
        # The half-width is at most either side's reach from the joint's plane (below): a
        # band does not run past the end of a limb (a foot beyond a short ankle, a tail tip).
        # It stays symmetric about that plane, so the bend sits where the bones' corner is (a
        # lopsided band moved the quadruped's feet by half a foot's length). Measured on the
        # quadruped: a cap at half the reach lets the feet land closer to their bones (0.21
        # against 0.34 from LBS's, ankles 90°) but self-intersects more than DQS (133 > 127).
        # Only the joint's own bones take its band: c and its descendants, a and its
        # ancestors, and c's siblings (they meet at this joint). A cousin's face (the next
        # finger's palm) sits at another joint: taking this one's bend and bend stretch too,
        # RobotExpressive's palm faces lay in up to 10 bands and turned inside out.
        kin = anc[:, c] | anc[a, :]
        kin[joints.child[joints.parent == a]] = True
        faces = np.concatenate([by_owner[b] for b in np.nonzero(kin)[0]])
        faces = faces[in_pieces[piece[faces]]]
        c_face = anc[owner[faces], c][:, None]
        g = dist[triangles[faces]]
        gs = np.where(c_face, g, -g) + shift
        finite = np.isfinite(gs)
        reach_c = gs[finite & c_face].max(initial=0.0)
        reach_a = -gs[finite & ~c_face].min(initial=0.0)
        if min(REACH * reach_c, REACH * reach_a) < w and not finite.all():
            # A corner the search reaches only past the limit: its side reaches past the band.
            if component is None:
                component = connected_components(graph, directed=True, connection="weak")[1]
            reached = np.zeros(int(component.max()) + 1, bool)
            reached[component[boundary]] = True
            beyond = ~finite & reached[component[triangles[faces]]]
            if (beyond & c_face).any():
                reach_c = np.inf
            if (beyond & ~c_face).any():
                reach_a = np.inf
        w = min(w, REACH * reach_c, REACH * reach_a)
        width[j] = w
        if w <= 0:
            continue
        # Every corner of a face touching the band: its own h (from its vertex) and the
        # face's mean h (`blend_map` says which the map's linear part and pivot use).
        faces = np.sort(faces[(np.abs(gs) < w).any(axis=1)])
        c_side = anc[owner[faces], c]
        gc = np.where(c_side, 1.0, -1.0)[:, None] * dist[triangles[faces]] + shift
        uc = np.clip(gc / w, -1.0, 1.0)
        hc = profile(uc)
        face_h = hc[:, 0] / 3.0 + hc[:, 1] / 3.0 + hc[:, 2] / 3.0
        slope = profile_slope(uc)
        face_slope = slope[:, 0] / 3.0 + slope[:, 1] / 3.0 + slope[:, 2] / 3.0
        out_bend.append(np.repeat(bend_lever(skeleton.heads[c], d, w, face_slope,
                                             centroids[faces]), CORNERS, axis=0))
        out_p.append((CORNERS * faces[:, None] + np.arange(CORNERS)).ravel())
        out_j.append(np.full(CORNERS * len(faces), j))
        out_h.append(hc.ravel())
        if blend_map == "bone":
            # The pivot sits on the owner's bone and moves rigidly with it: 1 on c's side, 0 on
            # the other (the skin turns about the bone polyline, which keeps its corner).
            out_hf.append(np.repeat(c_side.astype(np.float64), CORNERS))
        else:
            out_hf.append(np.repeat(face_h, CORNERS))
    cat = _cat
    h, hf = cat(out_h, np.float64), cat(out_hf, np.float64)
    point, joint = cat(out_p, np.int64), cat(out_j, np.int64)
    bend = np.concatenate(out_bend) if out_bend else np.zeros((0, 4))
    if len(point):
        share = sibling_shares(point, joint, hf, owner[point // CORNERS], joints, anc)
        h, hf = h * share, hf * share
        bend = np.concatenate([bend[:, :1] * share[:, None], bend[:, 1:]], axis=1)
    if blend_map == "face":
        h = hf
    elif blend_map == "joint":
        hf = h
    return BandSamples(point, joint, h, radius, width, hf, bend)


def sibling_shares(point, joint, h_face, point_owner, joints, anc):
    """(samples,) each parent-side sample's share among the point's bands of joints with the
    same parent bone (siblings: a pelvis's spine, tail and legs), in proportion to their h:
    a face blends toward the child it sits next to, not toward every child at once (composed
    whole, the quadruped's pelvis faces turned by the sum of four half-rotations, 58° from
    their bone at the branching pose; README, Defaults and why)."""
    share = np.ones(len(point))
    sel = np.nonzero(~anc[point_owner, joints.child[joint]])[0]
    if not len(sel):
        return share
    h = h_face[sel]
    _, group = np.unique(point[sel] * len(anc) + joints.parent[joint[sel]],
                         return_inverse=True)
    total = np.bincount(group, h)[group]
    share[sel] = np.where(total > 0, h / np.maximum(total, 1e-300), 1.0)
    return share


def limb_direction(skeleton, parent, child):
    """(k, 3) the limb's rest direction at joints (parent, child): the mean of the two axes."""
    d = skeleton.axes[parent] + skeleton.axes[child]
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(norm > 1e-6, d / np.maximum(norm, 1e-12), skeleton.axes[child])


def bend_lever(joint, d, w, slope, centroid):
    """(k, 4) per band point: dh/du of its face and m/w, m = d × (centroid − joint), d the
    limb's rest direction at the joint (limb_direction): a bend of angle Δ about axis n
    stretches the face along d by 1 + dh/du (2μ(Δ) − Δ n·m/w) (targets, bend_stretch;
    DESIGN.md §1.2)."""
    lever = np.cross(d, centroid - joint) / w
    return np.concatenate([slope[:, None], lever], axis=1)


def bone_bands(skeleton, owner, joints, jb, point_t, point_face, centroids):
    """The bone band: a fraction jb of each bone's length on both sides of a connected joint,
    only between the joint's two bones; a parent's face blends toward its nearest child.
    point_t is unclipped: a point of one owner lying past the joint (skin weights' regions
    often reach over it) takes the other side's share by how far past it lies, so h is
    continuous across the joint plane, not across the owners' boundary (measured, RiggedSimple
    135° with owners from weights: 40 fold-overs, smallest face 0.26 -> see README)."""
    p_owner = owner[point_face]
    connected = skeleton.connected_to_parent()
    out_p, out_j, out_h = [], [], []
    nearest_child = {}
    for j, (a, c) in enumerate(zip(joints.parent, joints.child, strict=True)):
        if skeleton.parents[c] != a or not connected[c]:
            continue
        kids = [k for k in range(joints.count) if joints.parent[k] == a]
        if a not in nearest_child:
            faces = np.nonzero(owner == a)[0]
            dist = np.stack([segment_distance(centroids[faces], skeleton.heads[joints.child[k]],
                                              skeleton.tails[joints.child[k]]) for k in kids], 1)
            best = np.full(len(owner), -1, dtype=np.int64)
            best[faces] = np.array(kids)[np.argmin(dist, axis=1)]
            nearest_child[a] = best
        own_c = np.nonzero((p_owner == c) & (joints.head_joint[point_face] == j))[0]
        u_c = point_t[own_c] / jb
        own_a = np.nonzero((p_owner == a) & (nearest_child[a][point_face] == j))[0]
        u_a = (1.0 - point_t[own_a]) / jb
        for pts, u, sign in ((own_c, u_c, 1.0), (own_a, u_a, -1.0)):
            inside = u < 1.0
            u = np.maximum(u[inside], -1.0)
            out_p.append(pts[inside])
            out_j.append(np.full(int(inside.sum()), j))
            out_h.append(0.5 + sign * 0.5 * np.sign(u) * smoothstep(np.abs(u)))
    cat = _cat
    width = jb * skeleton.lengths[joints.child]
    h = cat(out_h, np.float64)
    return BandSamples(cat(out_p, np.int64), cat(out_j, np.int64), h, width * 0.0, width, h,
                       np.zeros((len(h), 4)))


def _cat(xs, dtype):
    return np.concatenate(xs).astype(dtype) if xs else np.zeros(0, dtype)
