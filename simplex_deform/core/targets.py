"""Per-face target transforms: bone transforms, twist spreading and joint blending (DESIGN.md §1.2).

A face's target is its owner bone's map applied to the face's rest simplex points (system.py).
With twist spreading or joint blending on, that map depends on the point's parameter t in [0, 1]
along the bone. Maps are evaluated for a small set of *drivers*, each an (owner, neighbour, side, t)
sample; a point's map is a fixed linear combination of at most two drivers (piecewise-linear in t),
so every frame is linear in the drivers' transforms (the Φ path of DESIGN.md §1.3). With
`levels=None` every point is its own driver: the exact maps.

Twist spreading and joint blending act only where one connected piece of the mesh spans both
bones of a joint (DESIGN.md §1.5): a face twists only when its piece also holds faces of its
owner's parent, and blends only toward a neighbour bone that owns faces of its piece. A piece
owned by one bone gets that bone's plain map.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .errors import InvalidInputError
from .rotations import (
    axis_angle_matrix,
    matrix_from_quat,
    polar,
    quat_from_matrix,
    slerp,
    twist_angle,
)
from .skeleton import segment_distance

# Blend sides: the face is near its owner's head (neighbour = parent) or tail (neighbour = child).
SIDE_NONE, SIDE_HEAD, SIDE_TAIL = 0, 1, 2


@dataclass(frozen=True)
class TargetSettings:
    twist: bool = False
    joint_blend: float = 0.0
    levels: int | None = 16  # samples per twisting bone or blend band; None = exact per point

    def __post_init__(self):
        if not np.isfinite(self.joint_blend) or not 0.0 <= self.joint_blend <= 0.5:
            raise InvalidInputError(
                f"joint_blend must be in [0, 0.5] (a fraction of the bone length), "
                f"got {self.joint_blend}"
            )
        if self.levels is not None and self.levels < 2:
            raise InvalidInputError(f"levels must be at least 2 or None, got {self.levels}")

    @property
    def is_plain(self):
        """Targets are the bone transforms themselves (no dependence on t)."""
        return not self.twist and self.joint_blend == 0.0


@dataclass(frozen=True)
class Drivers:
    """Driver samples (K of them) and the sparse (m, K) map from drivers to face targets."""

    owner: np.ndarray  # (K,) bone index, -1 = the rest shape (identity)
    neighbour: np.ndarray  # (K,) bone blended with, -1 = none
    side: np.ndarray  # (K,) SIDE_*
    t: np.ndarray  # (K,) parameter along the owner
    twist: np.ndarray  # (K,) bool: the owner's twist is spread along it
    point_weights: sp.csr_matrix  # (P, K) from drivers to the maps at points; rows sum to 1

    @property
    def count(self):
        return len(self.owner)


def piece_bones(piece, owner, n_bones):
    """Sorted keys piece * n_bones + bone of every (piece, bone) pair where the bone owns a face."""
    owned = owner >= 0
    return np.unique(piece[owned] * n_bones + owner[owned])


def owns_in_piece(keys, piece, bones, n_bones):
    """True where bone `bones[i]` owns some face of piece `piece[i]` (bone -1: False)."""
    ok = bones >= 0
    out = np.zeros(len(bones), bool)
    out[ok] = np.isin(piece[ok] * n_bones + bones[ok], keys)
    return out


def face_parameters(skeleton, centroids, owner, settings, t_range=None, piece=None):
    """Each face's t along its owner, its blend neighbour and side, and whether its owner's
    twist is spread over it (rest geometry).

    t_range (lo, hi) per face, from its corners: a face overlapping a blend band blends even
    when its centroid lies outside it (coarse meshes with faces longer than the band).
    piece (faces,) connected-piece label: a face blends or twists only with bones owning faces
    of its own piece (None: the whole mesh is one piece)."""
    m = len(owner)
    t = np.ones(m)
    neighbour = np.full(m, -1, dtype=np.int64)
    side = np.zeros(m, dtype=np.int64)
    twist = np.zeros(m, bool)
    owned = owner >= 0
    if skeleton is None or not owned.any():
        return t, neighbour, side, twist
    piece = np.zeros(m, dtype=np.int64) if piece is None else np.asarray(piece, np.int64)
    b = owner[owned]
    rel = centroids[owned] - skeleton.heads[b]
    t[owned] = np.clip((rel * skeleton.axes[b]).sum(axis=1) / skeleton.lengths[b], 0.0, 1.0)
    parents = skeleton.parents
    keys = piece_bones(piece, owner, skeleton.count)
    parent_of_face = np.where(owned, parents[np.maximum(owner, 0)], -1)
    with_parent = owns_in_piece(keys, piece, parent_of_face, skeleton.count)
    if settings.twist:
        twist = with_parent
    jb = settings.joint_blend
    if jb <= 0.0:
        return t, neighbour, side, twist
    connected = skeleton.connected_to_parent()
    t_lo, t_hi = (t, t) if t_range is None else t_range
    u_head = np.where(with_parent & connected[np.maximum(owner, 0)], t_lo / jb, np.inf)
    u_tail = np.full(m, np.inf)
    tail_child = np.full(m, -1, dtype=np.int64)
    children = np.nonzero(connected)[0]
    for bone in np.unique(parents[children]):
        kids = children[parents[children] == bone]
        faces = np.nonzero(owner == bone)[0]
        if len(faces) == 0:
            continue
        dist = np.stack([segment_distance(centroids[faces], skeleton.heads[k], skeleton.tails[k])
                         for k in kids], axis=1)
        in_piece = np.stack([owns_in_piece(keys, piece[faces], np.full(len(faces), k),
                                           skeleton.count) for k in kids], axis=1)
        dist[~in_piece] = np.inf
        reach = np.isfinite(dist).any(axis=1)
        faces, dist = faces[reach], dist[reach]
        tail_child[faces] = kids[np.argmin(dist, axis=1)]
        u_tail[faces] = (1.0 - t_hi[faces]) / jb
    head = (u_head < 1.0) & (u_head <= u_tail)
    tail = (u_tail < 1.0) & ~head
    neighbour[head] = parents[owner[head]]
    side[head] = SIDE_HEAD
    neighbour[tail] = tail_child[tail]
    side[tail] = SIDE_TAIL
    return t, neighbour, side, twist


T_RANGE = (-1.0, 2.0)  # point parameters beyond the bone's ends, for blending across a joint


def point_parameters(skeleton, points, bone):
    """t of each point projected on its bone's rest axis (0 at the head, 1 at the tail), within
    T_RANGE: a point past its bone's end (its owner's region reaches over the joint, as skin
    weights often do) blends by how far past the joint it lies, not by where its owner ends."""
    rel = points - skeleton.heads[bone]
    return np.clip((rel * skeleton.axes[bone]).sum(axis=1) / skeleton.lengths[bone], *T_RANGE)


def _group_samples(side, twist, jb, levels):
    """The t samples of a driver group: piecewise-linear breakpoints covering [0, 1].

    Twisting bones get `levels` samples along the whole bone; a blend band gets about
    `levels * joint_blend` more (at least 4) inside the band, where the map also turns.
    """
    grid = np.linspace(0.0, 1.0, levels) if twist else np.array([0.0, 1.0])
    if side == SIDE_NONE:
        return grid if twist else np.array([1.0])
    band = np.linspace(-jb, jb, max(7, 2 * int(np.ceil(levels * jb)) + 1))
    if side == SIDE_TAIL:
        band = 1.0 - band
    inside = (grid > jb) if side == SIDE_HEAD else (grid < 1.0 - jb)
    return np.unique(np.concatenate([band, grid[inside]]))


def _driver_key(bone, neighbour, side, t, twist, jb):
    """Samples outside a blend band are the bone's own map: share them with the unblended group."""
    if side == SIDE_HEAD and t >= jb or side == SIDE_TAIL and t <= 1.0 - jb:
        return (bone, -1, SIDE_NONE, t, twist)
    return (bone, neighbour, side, t, twist)


def build_drivers(skeleton, centroids, owner, settings, points, point_face, piece=None,
                  plain_points=None):
    """Drivers for faces (owner per face, blend side from its centroid) and the weights of the
    given points (each belonging to face point_face[p], usually its simplex points). piece
    (faces,) the connected piece of each face (face_parameters); plain_points (P,) points that
    follow their owner's plain map (a pin on its bone), whatever their face's target."""
    owner = np.asarray(owner, dtype=np.int64)
    p_owner = owner[point_face]
    t = np.ones(len(points))
    if skeleton is not None and (p_owner >= 0).any():
        sel = p_owner >= 0
        t[sel] = point_parameters(skeleton, points[sel], p_owner[sel])
    t_lo = np.full(len(owner), np.inf)
    t_hi = np.full(len(owner), -np.inf)
    np.minimum.at(t_lo, point_face, t)
    np.maximum.at(t_hi, point_face, t)
    _, neighbour, side, twist = face_parameters(skeleton, centroids, owner, settings,
                                                (t_lo, t_hi), piece)
    if settings.levels is None:
        weights = sp.identity(len(points), format="csr")
        return Drivers(p_owner, neighbour[point_face], side[point_face], t, twist[point_face],
                       weights)
    keys = np.stack([owner, neighbour, side, twist], axis=1)
    groups, group_of_face = np.unique(keys, axis=0, return_inverse=True)
    group_of_point = group_of_face.reshape(-1)[point_face]
    plain = np.zeros(len(points), bool) if plain_points is None else np.asarray(plain_points)
    group_of_point = np.where(plain, -1, group_of_point)
    index = {}  # driver key -> driver number
    rows, cols, vals = [], [], []
    jb = settings.joint_blend
    by_group = np.argsort(group_of_point, kind="stable")
    bounds = np.searchsorted(group_of_point[by_group], np.arange(len(groups) + 1))
    pinned = np.nonzero(plain)[0]  # each its owner's plain map
    bones, which = np.unique(p_owner[pinned], return_inverse=True)
    ids = np.array([index.setdefault((int(b), -1, SIDE_NONE, 1.0, 0), len(index))
                    for b in bones], dtype=np.int64)
    rows.append(pinned)
    cols.append(ids[which] if len(ids) else np.zeros(0, np.int64))
    vals.append(np.ones(len(pinned)))
    for g, (b, n, s, tw) in enumerate(groups):
        pts = by_group[bounds[g]:bounds[g + 1]]
        samples = _group_samples(s, bool(tw), jb, settings.levels)
        ids = np.array([index.setdefault(_driver_key(b, n, s, float(x), int(tw), jb), len(index))
                        for x in samples])
        if len(samples) == 1:
            rows.append(pts)
            cols.append(np.full(len(pts), ids[0]))
            vals.append(np.ones(len(pts)))
        else:
            pos = np.interp(t[pts], samples, np.arange(len(samples)))
            lo = np.minimum(np.floor(pos).astype(np.int64), len(samples) - 2)
            w = pos - lo
            rows += [pts, pts]
            cols += [ids[lo], ids[lo + 1]]
            vals += [1.0 - w, w]
    table = np.array(list(index), dtype=np.float64).reshape(-1, 5)
    weights = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(len(points), len(index)),
    )
    weights.eliminate_zeros()
    return Drivers(table[:, 0].astype(np.int64), table[:, 1].astype(np.int64),
                   table[:, 2].astype(np.int64), table[:, 3], table[:, 4] > 0, weights)


def bone_twists(skeleton, transforms):
    """Each bone's twist angle about its own rest axis relative to its parent (0 for roots)."""
    rot, _ = polar(transforms[:, :, :3])
    parents = skeleton.parents
    rel = np.swapaxes(rot[np.maximum(parents, 0)], 1, 2) @ rot
    phi = twist_angle(quat_from_matrix(rel), skeleton.axes)
    return np.where(parents >= 0, phi, 0.0)


def _bone_map_at(skeleton, transforms, twist, bone, t):
    """Affine (3, 4) of `bone` at parameter t: its transform after the spread twist pre-rotation
    Twist(-(1-t) phi) about its rest axis through its rest head (DESIGN.md §1.2); twist the
    angle phi of each entry (0 where the twist is not spread)."""
    m = transforms[bone, :, :3]
    head = skeleton.heads[bone]
    tw = axis_angle_matrix(skeleton.axes[bone], -(1.0 - np.clip(t, 0.0, 1.0)) * twist)
    a = m @ tw
    moved_head = np.einsum("kij,kj->ki", m, head) + transforms[bone, :, 3]
    trans = moved_head - np.einsum("kij,kj->ki", a, head)
    return a, trans


def driver_transforms(skeleton, transforms, drivers, settings):
    """The (K, 3, 4) target of every driver for one pose."""
    count = drivers.count
    out = np.tile(np.eye(3, 4), (count, 1, 1))
    owned = drivers.owner >= 0
    if not owned.any():
        return out
    if settings.is_plain:
        out[owned] = transforms[drivers.owner[owned]]
        return out
    twists = bone_twists(skeleton, transforms) if settings.twist else np.zeros(skeleton.count)
    idx = np.nonzero(owned)[0]
    b = drivers.owner[idx]
    a_own, t_own = _bone_map_at(skeleton, transforms, twists[b] * drivers.twist[idx], b,
                                drivers.t[idx])
    out[idx, :, :3] = a_own
    out[idx, :, 3] = t_own
    blend = drivers.side[idx] != SIDE_NONE
    if not blend.any():
        return out
    j = idx[blend]
    b, n, s, t = drivers.owner[j], drivers.neighbour[j], drivers.side[j], drivers.t[j]
    head_side = s == SIDE_HEAD
    # The joint is the child's rest head; the neighbour is taken at its end on the joint.
    joint = skeleton.heads[np.where(head_side, b, n)]
    a_o, t_o = a_own[blend], t_own[blend]
    # A child blended with shares this piece with its parent: its twist is spread here.
    a_n, t_n = _bone_map_at(skeleton, transforms, twists[n], n, np.where(head_side, 1.0, 0.0))
    # Signed position from the joint in band widths: 0.5 at the joint, the neighbour's map
    # past it (a face of the owner lying over the joint).
    u = np.clip(np.where(head_side, t, 1.0 - t) / settings.joint_blend, -1.0, 1.0)
    alpha = 0.5 + 0.5 * np.sign(u) * _smoothstep(np.abs(u))
    r_o, p_o = polar(a_o)
    r_n, p_n = polar(a_n)
    rot = matrix_from_quat(slerp(quat_from_matrix(r_n), quat_from_matrix(r_o), alpha))
    stretch = (1 - alpha)[:, None, None] * p_n + alpha[:, None, None] * p_o
    a = rot @ stretch
    moved_joint = ((1 - alpha)[:, None] * (np.einsum("kij,kj->ki", a_n, joint) + t_n)
                   + alpha[:, None] * (np.einsum("kij,kj->ki", a_o, joint) + t_o))
    out[j, :, :3] = a
    out[j, :, 3] = moved_joint - np.einsum("kij,kj->ki", a, joint)
    return out


def _smoothstep(u):
    return u * u * (3.0 - 2.0 * u)
