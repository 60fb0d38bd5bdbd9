"""Per-face target transforms: bone transforms, twist spreading and joint blending (DESIGN.md §1.2).

A face's target is its owner bone's map applied to the face's rest simplex points (system.py).
Maps are evaluated for a set of *drivers*; a point's map is a fixed linear combination of
drivers, so every frame is linear in the drivers' transforms (the Φ path of DESIGN.md §1.3).

A driver's map is a chain: a base bone's map F_base (with its spread twist), then steps, each a
joint j = (a, c) taken to a fraction h: G_j^h ∘ Tw_c(τ φ_c), where G_j = F_a^-1 F_c Tw_c(-φ_c) is
the joint's relative map without c's own twist, raised to h about the joint (rotation slerped
from the identity, stretch interpolated, pivot the rest joint). h is the joint's band parameter
(bands.py): 1 on c's side beyond the band, 0 on the other, 1/2 on the boundary between the two
owners' regions. τ, the twist after the step in units of c's φ, is 1 past c's bone and, with
the twist spread, turned in along c and along its parent (twist_shares). One joint reproduces
the two-bone blend; a short bone in a wide band gets the product of both of its joints (the
band spills through it); at a branch, each child's joint acts only where its boundary is near.

Points outside every band use their owner's map, sampled along the bone where the twist is
spread (piecewise-linear in t, `levels` samples); points inside a band are exact (one driver
per distinct mesh vertex and chain).

Per frame (DESIGN.md §1.3) each distinct base and step is evaluated once and the chains are
products over a trie of their shared prefixes (ChainPlan); the bend stretch of a (driver D,
joint j) pair needs only the vector M_D d_j and the joint's 4 coefficients (driver_transforms),
and the bend volume's widening of the limb is part of each band step's map (_widenings).

Twist spreading and joint blending act only where one connected piece of the mesh spans both
bones of a joint (DESIGN.md §1.5). A piece owned by one bone gets that bone's plain map.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import bands as bandlib
from .errors import InvalidInputError
from .mesh import triangle_areas
from .rotations import (
    axis_angle_matrix,
    matrix_from_quat,
    polar,
    quat_from_matrix,
    slerp,
    twist_angle,
)
from .skeleton import bone_depths, inverse_of_invertible, invertible

BANDS = ("limb", "bone")
BLEND_MAPS = ("face", "bone", "joint")
# The extension's defaults, chosen with `bench --quality` and the real-character tests (README,
# "Defaults and why"): twist spreading on, the limb band 2.5 limb radii on each side of every
# joint, 0.8 of the bend stretch, three quarters of the volume it takes given back.
DEFAULT_TWIST = True
DEFAULT_JOINT_BLEND = 2.5  # the limb band's half-width in radii
DEFAULT_BEND_STRETCH = 0.8
DEFAULT_BEND_VOLUME = 0.75
LIMB_BLEND_MAX = 4.0  # joint_blend with band="limb": the half-width in local radii
BONE_BLEND_MAX = 0.5  # band="bone" (legacy): a fraction of the bone length


@dataclass(frozen=True)
class TargetSettings:
    twist: bool = False
    joint_blend: float = 0.0  # the user's scale on the band (0 = the paper's hard boundary)
    levels: int | None = 16  # samples per twisting bone; None = exact per point
    band: str = "limb"  # "limb": surface band scaled by the local radius; "bone": legacy
    # How a band face's corners are mapped (driver_transforms), measured (README, "Defaults
    # and why"): "face": all by the face's mean fraction h (one linear map per face: no fold
    # from the band's own geometry, but a bend rounds the corner and a limb's end lands short
    # of its bone); "bone": each point by its own h about its projection on the owner's bone,
    # which moves rigidly with the bone (the skin turns about the bone polyline: the ends
    # follow the bones, the inside of a thick bend folds); "joint": each point by its own h
    # about the joint (before issue 11).
    blend_map: str = "face"
    # Bend stretch (limb band): the share, 0-1, of the bent-beam stretch each band face
    # takes along the limb (the inside of a bend shortened, the outside lengthened) that makes
    # the band's shape end where the bones put it (_bend_parameters; README "Defaults and why").
    bend_stretch: float = 0.0
    # Bend volume (with the bend stretch): the share γ, 0-1, of the volume the stretch takes
    # from the band (its neutral axis shortened) given back by widening the limb's cross-
    # section by σ^(-γ/2), σ the band's mean stretch along the limb there (_widenings).
    bend_volume: float = 0.0

    def __post_init__(self):
        if self.blend_map not in BLEND_MAPS:
            raise InvalidInputError(
                f"blend_map must be one of {BLEND_MAPS}, got {self.blend_map!r}")
        if self.band not in BANDS:
            raise InvalidInputError(f"band must be one of {BANDS}, got {self.band!r}")
        top = LIMB_BLEND_MAX if self.band == "limb" else BONE_BLEND_MAX
        if not np.isfinite(self.joint_blend) or not 0.0 <= self.joint_blend <= top:
            unit = "the band's half-width in limb radii" if self.band == "limb" else \
                "a fraction of the bone length"
            raise InvalidInputError(
                f"joint_blend must be in [0, {top}] ({unit}), got {self.joint_blend}"
            )
        if not np.isfinite(self.bend_stretch) or not 0.0 <= self.bend_stretch <= 1.0:
            raise InvalidInputError(f"bend_stretch must be in [0, 1], got {self.bend_stretch}")
        if not np.isfinite(self.bend_volume) or not 0.0 <= self.bend_volume <= 1.0:
            raise InvalidInputError(f"bend_volume must be in [0, 1], got {self.bend_volume}")
        if self.levels is not None and self.levels < 2:
            raise InvalidInputError(f"levels must be at least 2 or None, got {self.levels}")

    @property
    def is_plain(self):
        """Targets are the bone transforms themselves (no dependence on t)."""
        return not self.twist and self.joint_blend == 0.0


@dataclass(frozen=True)
class Drivers:
    """K driver chains and the sparse (P, K) map from drivers to the maps at points."""

    owner: np.ndarray  # (K,) base bone, -1 = the rest shape (identity)
    base_joint: np.ndarray  # (K,) joint whose twist φ turns the base (-1: none)
    base_twist: np.ndarray  # (K,) the base's pre-rotation Tw(base_twist · φ), e.g. -(1 - t)
    step_joint: np.ndarray  # (K, S) joints of the chain, root-most first, -1 = none
    step_h: np.ndarray  # (K, S) the fraction of each joint
    step_twist: np.ndarray  # (K, S) τ: the child's twist after the step, in units of its φ
    step_h_face: np.ndarray  # (K, S) the fraction at the driver's face (its pivot's map)
    pivot: np.ndarray  # (K, 3) rest point each step turns the driver about (see driver_transforms)
    joint_parent: np.ndarray  # (J,) effective parent of each joint
    joint_child: np.ndarray  # (J,)
    point_weights: sp.csr_matrix  # (P, K) rows sum to 1
    band_radius: np.ndarray = None  # (J,) the limb's radius at each joint (0: no band)
    band_width: np.ndarray = None  # (J,) half-width of each joint's band
    # The bend stretch of (driver, joint) pairs (_DriverTable._stretch_terms): 4 vector terms
    # per pair, stretch_weights (P, 4E) the points' weights on them, canonical CSR with all
    # 4 terms of each (point, pair) stored, adjacent (zeros included).
    stretch_source: np.ndarray = None  # (E,) the driver whose map is stretched
    stretch_joint: np.ndarray = None  # (E,) the joint whose bend stretches it
    stretch_weights: sp.csr_matrix = None
    plan: "ChainPlan" = None  # how a frame evaluates the chains (chain_plan)
    stretch_limits: np.ndarray = None  # (J, 2) max h' and max h'|l| of each joint's band
    # Joints whose bands share points (a short bone's two ends): the pairs (P, 2) and, over
    # their shared points, max h' and h'|l| of the first joint, then of the second (P, 4).
    overlap_joints: np.ndarray = None
    overlap_limits: np.ndarray = None

    @property
    def count(self):
        return len(self.owner)

    @property
    def stretch_terms(self):
        return 0 if self.stretch_source is None else 4 * len(self.stretch_source)

    @property
    def t(self):
        """Of unchained drivers, 1 + the base's twist: the parameter along the owner where the
        child turns all of its head joint's twist (1 where the twist is not spread)."""
        return np.where(self.base_joint >= 0, 1.0 + self.base_twist, 1.0)


def point_parameters(skeleton, points, bone):
    """t in [0, 1] of each point projected on its bone's rest segment. (The dot product is
    summed by coordinate over contiguous columns: the same sums, 2.5x faster than rows.)"""
    heads, axes = skeleton.heads.T, skeleton.axes.T
    along = _column(points, 0) - heads[0].take(bone)
    along *= axes[0].take(bone)
    for c in range(1, points.shape[1]):
        part = _column(points, c) - heads[c].take(bone)
        part *= axes[c].take(bone)
        along += part
    along /= skeleton.lengths.take(bone)
    return np.clip(along, 0.0, 1.0, out=along)


def _column(a, c):
    return np.ascontiguousarray(a[:, c])


def point_vertices(points, n_corner_points, corner_vertex=None):
    """A vertex index per simplex corner point (points at the same rest position share one),
    -1 for the points after the corners: the mesh's connectivity as the bands see it.
    corner_vertex (n_corner_points,): the mesh vertex each corner point sits on, when known:
    then each vertex's position is ranked once, not each of its corners (the same numbering,
    0.2 s -> 0.05 s at 150k vertices)."""
    out = np.full(len(points), -1, dtype=np.int64)
    if not n_corner_points:
        return out
    p = points[:n_corner_points]
    if corner_vertex is not None:
        corner_vertex = np.asarray(corner_vertex, np.int64)
        one_corner = np.full(int(corner_vertex.max()) + 1, -1, np.int64)
        one_corner[corner_vertex] = np.arange(n_corner_points)
        used = np.nonzero(one_corner >= 0)[0]
        label = np.full(len(one_corner), -1, np.int64)
        label[used] = _row_ranks(p[one_corner[used]])
        out[:n_corner_points] = label[corner_vertex]
    else:
        out[:n_corner_points] = _row_ranks(p)
    return out


def _row_ranks(rows):
    """The rank of each row among the distinct rows, in lexicographic order (np.unique's
    numbering, 3x faster than np.unique(axis=0))."""
    order = np.lexsort(rows.T[::-1])
    ranked = rows[order]
    new = np.ones(len(rows), bool)
    new[1:] = (ranked[1:] != ranked[:-1]).any(axis=1)
    out = np.empty(len(rows), np.int64)
    out[order] = np.cumsum(new) - 1
    return out


def build_drivers(skeleton, centroids, owner, settings, points, point_face, piece=None,
                  corner_vertex=None, areas=None, band_distance=None):
    """Drivers for faces (owner per face) and the weights of the given points (each belonging
    to face point_face[p]; the first 3 per face are its corners in face order, as the
    deformer builds them; further points, e.g. orphan vertices, follow their face's owner).
    piece (faces,) the connected piece of each face (None: one piece); corner_vertex
    (3 faces,) the mesh vertex of each corner and areas (faces,) the faces' areas, if known
    (point_vertices, twist_shares); band_distance: where the limb bands measure their surface
    distances (bands.limb_bands' distance; None: along this mesh's edges)."""
    owner = np.asarray(owner, dtype=np.int64)
    m = len(owner)
    piece = np.zeros(m, dtype=np.int64) if piece is None else np.asarray(piece, np.int64)
    p_owner = owner[point_face]
    t = np.ones(len(points))
    if skeleton is not None and (p_owner >= 0).any():
        sel = p_owner >= 0
        t[sel] = point_parameters(skeleton, points[sel], p_owner[sel])
    if skeleton is None or not (owner >= 0).any():
        joints = bandlib.Joints(np.zeros(0, np.int64), np.zeros(0, np.int64),
                                np.full(m, -1, np.int64))
    else:
        joints = bandlib.face_joints(skeleton.parents, owner, piece)
    p_head = joints.head_joint[point_face]  # the joint (effective parent, owner) of each point
    twist = p_head >= 0 if settings.twist else np.zeros(len(points), bool)
    samples = _band_samples(skeleton, owner, piece, joints, settings, points, point_face, t,
                            centroids, corner_vertex, band_distance)
    in_band = np.zeros(len(points), bool)
    in_band[samples.point] = True
    share, tail = twist_shares(skeleton, joints, owner, piece, settings, points, centroids,
                               areas)
    table = _DriverTable()
    out = np.nonzero(~in_band)[0]  # outside every band: the owner's map (maybe twisted)
    _plain_drivers(table, out, p_owner[out], np.where(twist[out], p_head[out], -1),
                   tail[point_face[out]], t[out], settings.levels, share)
    band = np.nonzero(in_band)[0]
    quantised = settings.levels is not None and settings.blend_map != "bone"
    if len(band):
        pivot = None  # quantised steps do not turn about a pivot (chain_plan)
        if not quantised:
            # The pivot of "bone": the point's projection on its owner's bone.
            b = np.maximum(p_owner[band], 0)
            along = point_parameters(skeleton, points[band], b) * skeleton.lengths[b]
            pivot = np.zeros((len(points), 3))
            pivot[band] = skeleton.heads[b] + along[:, None] * skeleton.axes[b]
        _chain_drivers(table, band, samples, p_owner, twist, t, piece[point_face], joints,
                       skeleton, pivot, settings, share, owner, piece)
    return table.drivers(len(points), joints, samples, quantised)


def twist_shares(skeleton, joints, owner, piece, settings, points, centroids, areas=None):
    """(J,) the share f_j of each joint's twist its parent takes, and (faces,) each face's
    tail joint, whose share its owner takes (-1: none) (DESIGN.md §1.2, twist). The twist
    turns in along the parent (τ = f_j t), then along the child (τ = f_j + (1 - f_j) t). Its
    distortion on a bone is about (τ'φ)² Σ A r² / L² (faces' areas A, distances r from the
    bone): f_j = C_a/(C_a + C_c), C = L²/Σ A r² the torsional compliance, spends the least.
    Measured, 180°: tube 0.068 against 0.137 on the child alone; RiggedSimple (thicker on the
    parent's side) 0.0125 against 0.0136, by lengths alone 0.020. Only where the parent is a
    limb segment (the joint its only one in every piece it spans): a branch (a palm, a
    pelvis) takes none of its children's twists. None with the bone band. areas (faces,):
    the faces' areas, if known (else from their corners, the first points)."""
    share, tail = np.zeros(joints.count), np.full(len(owner), -1, np.int64)
    if not settings.twist or settings.band != "limb" or not joints.count:
        return share, tail
    n = len(skeleton.parents)
    on = joints.head_joint >= 0
    # The (piece, joint) pairs present, as one integer key each (np.unique(axis=0) sorts
    # bytes: 0.4 s at 150k vertices).
    key = _unique_ints(piece[on] * joints.count + joints.head_joint[on])[0]
    pairs = np.stack([key // joints.count, key % joints.count], axis=1)
    a, c = joints.parent[pairs[:, 1]], joints.child[pairs[:, 1]]  # per (piece, joint)
    _, inverse, count = np.unique(pairs[:, 0] * n + a, return_inverse=True, return_counts=True)
    single = np.ones(joints.count, bool)
    np.logical_and.at(single, pairs[:, 1], count[inverse.reshape(-1)] == 1)
    # Σ A r² of each (piece, bone), r the distance of a face's centroid from its bone.
    m = len(owner)
    area = triangle_areas(points, np.arange(3 * m).reshape(m, 3)) if areas is None \
        else areas  # corners come first
    b = np.maximum(owner, 0)
    along = point_parameters(skeleton, centroids, b)[:, None] * \
        (skeleton.tails[b] - skeleton.heads[b])
    r2 = ((centroids - skeleton.heads[b] - along) ** 2).sum(axis=1)
    keys, at = _unique_ints(piece * n + b)
    stiff = np.bincount(at, np.where(owner >= 0, area * r2, 0.0))

    def stiffness(key):
        i = np.minimum(np.searchsorted(keys, key), len(keys) - 1)
        return np.where(keys[i] == key, stiff[i], 0.0)

    # Compliances summed over the pieces a joint spans.
    length = skeleton.lengths
    c_a = np.bincount(pairs[:, 1], length[a] ** 2 / np.maximum(
        stiffness(pairs[:, 0] * n + a), 1e-300), minlength=joints.count)
    c_c = np.bincount(pairs[:, 1], length[c] ** 2 / np.maximum(
        stiffness(pairs[:, 0] * n + c), 1e-300), minlength=joints.count)
    share = np.where(single, c_a / np.maximum(c_a + c_c, 1e-300), 0.0)
    # Each face's tail joint: the joint with a share of its owner's (piece, bone), if any
    # (one at most: the parent's only joint there).
    take = share[pairs[:, 1]] > 0
    tail_key, tail_joint = pairs[take, 0] * n + a[take], pairs[take, 1]
    order = np.argsort(tail_key)
    tail_key, tail_joint = tail_key[order], tail_joint[order]
    if len(tail_key):
        face_key = piece * n + owner
        i = np.minimum(np.searchsorted(tail_key, face_key), len(tail_key) - 1)
        hit = (owner >= 0) & (tail_key[i] == face_key)
        tail[hit] = tail_joint[i[hit]]
    return share, tail


def _band_samples(skeleton, owner, piece, joints, settings, points, point_face, t, centroids,
                  corner_vertex=None, distance=None):
    if settings.joint_blend <= 0.0 or joints.count == 0:
        zero = np.zeros(joints.count)
        return bandlib.BandSamples(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0),
                                   zero, zero, np.zeros(0), np.zeros((0, 4)))
    m = len(owner)
    if settings.band == "bone":
        p_owner = np.maximum(owner[point_face], 0)
        rel = points - skeleton.heads[p_owner]
        reach = (rel * skeleton.axes[p_owner]).sum(axis=1) / skeleton.lengths[p_owner]
        samples = bandlib.bone_bands(skeleton, owner, joints, settings.joint_blend, reach,
                                     point_face, centroids)
        corner = samples.point < 3 * m  # points after the corners follow their owner's map
        return bandlib.BandSamples(samples.point[corner], samples.joint[corner],
                                   samples.h[corner], samples.radius, samples.width,
                                   samples.h_face[corner], samples.bend[corner])
    corners = 3 * m
    vertex = point_vertices(points, corners, corner_vertex)
    tris = vertex[:corners].reshape(m, 3)
    rest = np.zeros((int(tris.max()) + 1, 3))
    rest[tris.ravel()] = points[:corners]
    return bandlib.limb_bands(rest, tris, owner, piece, skeleton, joints,
                              settings.joint_blend, settings.blend_map, centroids, distance)


class _DriverTable:
    """Drivers added in blocks (arrays), and the (point, driver, weight) triples."""

    FIELDS = ("base", "base_joint", "base_twist", "step_joint", "step_h", "step_twist",
              "step_h_face", "pivot")

    def __init__(self):
        self.blocks = []
        self.count = 0
        self.rows, self.cols, self.vals = [], [], []
        self.stretch = []  # (points, drivers, weights, joints, bend (k, 4)) of band points

    def add(self, base, base_joint, base_twist, steps=None, pivot=None):
        """steps: (joint, h, τ, h_face) arrays (k, S) each, or None."""
        k = len(base)
        if steps is None:
            steps = (np.full((k, 0), -1, np.int64),) + (np.zeros((k, 0)),) * 3
        pivot = np.zeros((k, 3)) if pivot is None else pivot
        self.blocks.append((np.asarray(base, np.int64), np.asarray(base_joint, np.int64),
                            np.asarray(base_twist, np.float64)) + tuple(steps) + (pivot,))
        self.count += k
        return np.arange(self.count - k, self.count)

    def link(self, points, drivers, weights):
        self.rows.append(points)
        self.cols.append(drivers)
        self.vals.append(weights)

    def link_stretch(self, points, drivers, weights, joints, bend):
        """Band points whose driver's map is stretched by joint's bend (bands.bend_lever)."""
        on = bend[:, 0] != 0
        if on.all():
            self.stretch.append((points, drivers, weights, joints, bend))
        elif on.any():
            self.stretch.append((points[on], drivers[on], weights[on], joints[on], bend[on]))

    def _stretch_terms(self, n_points, n_joints, driver_id):
        """The bend stretch of each (driver D, joint j) pair as 4 vector terms (DESIGN.md
        §1.2): M_D's stretch M_D (I + s d d^T) - M_D moves a point x by s (d·(x − J)) M_D d,
        s = h' (2αμ) + Σ_k h' l_k (-αΔ n_k), so each band point weighs the pair's terms
        c_k M_D d (driver_transforms) by w [h', h' l] (d·(x − J) is the deformer's).
        driver_id: the final index of each driver added. Also (J, 2) per joint the largest
        h' and h'|l| of its band faces (_stretch_share)."""
        limits = np.zeros((n_joints, 2))
        if not self.stretch:
            return np.zeros((0, 2), np.int64), sp.csr_matrix((n_points, 0)), limits, \
                np.zeros((0, 2)), (np.zeros((0, 2), np.int64), np.zeros((0, 4)))
        pts, drv, w, jnt, bend = (np.concatenate(x) for x in zip(*self.stretch, strict=True))
        # Per joint: the largest h' and h' |l| of its band faces (bounds of the squeeze),
        # and each link's 4 values w [h', h' l] (by column: contiguous, 3x faster).
        slope = _column(bend, 0)
        values = np.empty((len(w), 4))
        values[:, 0] = w * slope
        squared = None  # |l|²
        for k in range(1, 4):
            arm = _column(bend, k)
            squared = arm * arm if squared is None else squared + arm * arm
            values[:, k] = w * (slope * arm)
        lever = slope * np.sqrt(squared)  # h' |l|
        np.maximum.at(limits[:, 0], jnt, slope)  # h' > 0 on every link (link_stretch)
        np.maximum.at(limits[:, 1], jnt, lever)
        overlaps = _overlap_limits(pts, jnt, slope, lever, n_joints)
        drv = driver_id[drv]
        # Pairs sorted by joint, then driver (the deformer's): one integer key per pair.
        span = int(drv.max()) + 1
        keys, back = _unique_ints(jnt * span + drv)
        pairs = np.stack([keys % span, keys // span], axis=1)
        # Per pair: its points' weighted sum of h' and of weights (_power_slopes).
        pair_slope = np.stack([np.bincount(back, w * slope, len(pairs)),
                               np.bincount(back, w, len(pairs))], axis=1)
        return pairs, _term_rows(pts, back, values, n_points, len(pairs)), limits, \
            pair_slope, overlaps

    def drivers(self, n_points, joints, samples, quantised):
        steps = max([b[3].shape[1] for b in self.blocks], default=0)

        def column(i, fill=0.0):
            parts = [b[i] for b in self.blocks]
            if 3 <= i <= 6:  # step arrays: pad to the longest chain
                parts = [np.concatenate([a, np.full((len(a), steps - a.shape[1]), fill,
                                                    dtype=a.dtype)], axis=1) for a in parts]
            return np.concatenate(parts)

        step_joint, step_h, step_tau, step_hf = column(3, -1), column(4), column(5), column(6)
        # Drop identity steps (a joint at h = 0 with no twist) and pack the rest to the front,
        # in order: a frame then evaluates only the steps a driver has.
        keep = (step_joint >= 0) & ((step_hf > 0) | (step_h > 0) | (step_tau != 0))
        width = int(keep.sum(axis=1).max()) if len(keep) and keep.size else 0
        slot = np.cumsum(keep, axis=1) - 1
        rows = np.nonzero(keep)
        packed = [np.full((len(keep), width), -1, np.int64)] + \
            [np.zeros((len(keep), width)) for _ in range(3)]
        for dst, src in zip(packed, (step_joint, step_h, step_tau, step_hf), strict=True):
            dst[rows[0], slot[rows]] = src[rows]
        base, base_joint, base_twist, pivot = column(0), column(1), column(2), column(7)
        plan, step_power = chain_plan(base, base_joint, base_twist, *packed, pivot,
                                      quantised)
        # Drivers whose chains end on one trie node are the same map (e.g. equal once their
        # identity steps are dropped): keep the first of each, and merge their weights.
        _, first, driver_id = np.unique(plan.chain_node, return_index=True, return_inverse=True)
        order = np.argsort(first)
        first = first[order]
        driver_id = np.argsort(order)[driver_id.reshape(-1)]
        weights = sp.csr_matrix(
            (np.concatenate(self.vals),
             (np.concatenate(self.rows), driver_id[np.concatenate(self.cols)])),
            shape=(n_points, len(first)))
        weights.eliminate_zeros()
        pairs, stretch_weights, limits, slope, overlaps = self._stretch_terms(
            n_points, joints.count, driver_id)
        plan = dataclasses.replace(
            plan, chain_node=plan.chain_node[first],
            power_slope=_power_slopes(len(plan.power_joint), plan.power_h_face, pairs, slope,
                                      packed[0][first], step_power[first]))
        return Drivers(base[first], base_joint[first], base_twist[first],
                       *(a[first] for a in packed), pivot[first], joints.parent,
                       joints.child, weights, samples.radius, samples.width,
                       pairs[:, 0].copy(), pairs[:, 1].copy(), stretch_weights, plan, limits,
                       *overlaps)


def _overlap_limits(points, joints, slope, lever, n_joints):
    """Pairs of joints whose bands stretch the same points, (P, 2) with the first < second,
    and over those points the largest h' and h'|l| of each (P, 4): bounds of the two joints'
    squeezes added up there (_stretch_share)."""
    key, back = _unique_ints(points * n_joints + joints)  # one entry per (point, joint)
    top = np.zeros((len(key), 2))
    np.maximum.at(top[:, 0], back, slope)
    np.maximum.at(top[:, 1], back, lever)
    point, joint = key // n_joints, key % n_joints  # sorted by point, then joint
    found = []
    for offset in range(1, len(key)):  # the k-th next entry of the same point: every pair
        a = np.arange(len(key) - offset)
        same = point[a] == point[a + offset]
        if not same.any():
            break
        a = a[same]
        found.append((joint[a], joint[a + offset], top[a], top[a + offset]))
    if not found:
        return np.zeros((0, 2), np.int64), np.zeros((0, 4))
    first, second, top_first, top_second = (np.concatenate(x) for x in zip(*found,
                                                                            strict=True))
    pair, back = _unique_ints(first * n_joints + second)
    out = np.zeros((len(pair), 4))
    for c, values in enumerate((top_first[:, 0], top_first[:, 1], top_second[:, 0],
                                top_second[:, 1])):
        np.maximum.at(out[:, c], back, values)
    return np.stack([pair // n_joints, pair % n_joints], axis=1), out


def _term_rows(rows, pairs, values, n_rows, n_pairs):
    """The (n_rows, 4 n_pairs) CSR matrix with values[e] (4 each) at row rows[e], columns
    4 pairs[e] + 0..3, duplicates summed, each (row, pair)'s 4 values stored (Drivers'
    stretch_weights): the entries are put in order once, as (row, pair), not 4 times as many
    (row, column) triplets (0.63 s -> 0.2 s at 150k vertices)."""
    k = values.shape[1]
    # The position of each entry in CSR order, found by scipy's conversion itself (a linear
    # bucket sort by row): 1-based entry numbers as data, exact in float64.
    order = sp.csr_matrix((np.arange(1.0, len(rows) + 1), (rows, pairs)),
                          shape=(n_rows, n_pairs))
    if order.nnz != len(rows):  # some (row, pair) twice: sum them as triplets
        cols = (k * pairs[:, None] + np.arange(k)).ravel()
        return sp.csr_matrix((values.ravel(), (np.repeat(rows, k), cols)),
                             shape=(n_rows, k * n_pairs))
    entry = order.data.astype(np.int64) - 1
    index = np.int32 if k * n_pairs < 2**31 and k * len(rows) < 2**31 else np.int64
    cols = (k * order.indices.astype(index)[:, None] + np.arange(k, dtype=index)).ravel()
    return sp.csr_matrix((values[entry].ravel(), cols, k * order.indptr.astype(index)),
                         shape=(n_rows, k * n_pairs))


def _plain_drivers(table, pts, owner, twist_joint, tail_joint, t, levels, share):
    """The owner's own map; with a spread twist piecewise-linear in t over `levels` samples
    (exact per point when levels is None): 1 - share of its head joint's twist turned in
    along the bone, and share of its tail joint's (twist_shares) as a step at h = 0."""
    if len(pts) == 0:
        return
    keys, inverse = unique_rows(np.stack([owner, twist_joint, tail_joint], axis=1))
    for (b, j, tj), sel in zip(keys, bandlib.groups(inverse, len(keys)), strict=True):
        tt = t[sel]
        sel = pts[sel]
        if b < 0 or (j < 0 and tj < 0):
            d = table.add(np.array([b]), [-1], [0.0])
            table.link(sel, np.full(len(sel), d[0]), np.ones(len(sel)))
            continue
        ts = tt if levels is None else np.linspace(0.0, 1.0, levels)
        k = len(ts)
        base_twist = (1.0 - share[j]) * (ts - 1.0) if j >= 0 else np.zeros(k)
        steps = None
        if tj >= 0:
            steps = (np.full((k, 1), tj), np.zeros((k, 1)), share[tj] * ts[:, None],
                     np.zeros((k, 1)))
        ids = table.add(np.full(k, b), np.full(k, j), base_twist, steps)
        if levels is None:
            table.link(sel, ids, np.ones(len(sel)))
            continue
        pos = np.interp(tt, ts, np.arange(levels))
        lo = np.minimum(np.floor(pos).astype(np.int64), levels - 2)
        w = pos - lo
        table.link(sel, ids[lo], 1.0 - w)
        table.link(sel, ids[lo + 1], w)


# Band fractions h are rounded to 1/H_LEVELS per band kind. Limb: 1/16 (a 90° joint: 2.8° at
# most; bench --quality moved by under 1% on every row against 1/64, and frames at 37k vertices
# cost 0.6x). Bone: 1/64, its points turning about the joint by their own fractions (at 1/16 a
# tube bent 120° lands 1.3% of its length from the exact maps).
H_LEVELS = {"limb": 16, "bone": 64}


RUN_ROWS = 1024  # unique_rows looks for runs of equal rows in longer inputs


def unique_rows(a, return_index=False):
    """np.unique(a, axis=0, return_inverse=True) (and return_index) for rows of few distinct
    values per column, far faster than sorting rows as bytes (5 s -> 0.3 s at 150k vertices):
    integer rows as one integer key of the columns' ranks (counted in a table where their
    range is small, no sort at all); other rows by one sort of a hash of each row, checked
    against the rows themselves, with the distinct rows then put in order."""
    a = np.asarray(a)
    if a.ndim != 2 or len(a) == 0 or a.shape[1] == 0:
        out = np.unique(a, axis=0, return_index=True, return_inverse=True)
        return out if return_index else (out[0], out[2])
    if len(a) > RUN_ROWS:
        # Runs of equal rows (a face's corners, a bone's faces) are ranked once, by their
        # first row: the same distinct rows, first occurrences and order.
        change = np.ones(len(a), bool)
        change[1:] = (a[1:] != a[:-1]).any(axis=1)
        heads = np.flatnonzero(change)
        if len(heads) < 0.75 * len(a):
            run = np.cumsum(change) - 1
            uniq, first, inverse = unique_rows(a[heads], return_index=True)
            return (uniq, heads[first], inverse[run]) if return_index else \
                (uniq, inverse[run])
    integer = np.issubdtype(a.dtype, np.integer) or a.dtype == bool
    got = _ranked_rows(a, table_only=True) if integer else None
    if got is None:
        got = _hashed_rows(a)
    if got is None:
        got = _ranked_rows(a)
    if got is None:  # too many combinations for one key: sort as bytes
        out = np.unique(a, axis=0, return_index=True, return_inverse=True)
        return out if return_index else (out[0], out[2].reshape(-1))
    first, inverse = got
    return (a[first], first, inverse) if return_index else (a[first], inverse)


def _small_range(values):
    """(lowest value, range) of integers when a table over the range is cheap, else None."""
    lo, hi = int(values.min()), int(values.max())
    return (lo, hi - lo + 1) if hi - lo < 4 * len(values) + 1024 else None


def _unique_ints(values, return_index=False):
    """np.unique(values, return_inverse=True) (and return_index) of integers: by a table of
    the values present where their range is small (no sort), else np.unique. Returns
    (distinct values, inverse) or (distinct values, first, inverse)."""
    small = _small_range(values)
    if small is None:
        out = np.unique(values, return_index=return_index, return_inverse=True)
        return out[:-1] + (out[-1].reshape(-1),)
    lo, span = small
    shifted = values - lo
    present = np.zeros(span, bool)
    present[shifted] = True
    distinct = np.flatnonzero(present)
    inverse = (np.cumsum(present) - 1)[shifted]
    if not return_index:
        return distinct + lo, inverse
    first = np.full(len(distinct), len(values), np.int64)
    np.minimum.at(first, inverse, np.arange(len(values)))
    return distinct + lo, first, inverse


def _ranked_rows(a, table_only=False):
    """(first, inverse) of unique_rows from one integer key of the columns' ranks (the rows'
    lexicographic order), or None when the key would overflow (or, table_only, when a
    column's or the key's range is too large for a table: no sort at all)."""
    key = np.zeros(len(a), dtype=np.int64)
    span = 1
    for column in a.T:
        if np.issubdtype(column.dtype, np.integer) or column.dtype == bool:
            column = column.astype(np.int64, copy=False)
            if table_only and _small_range(column) is None:
                return None
            values, rank = _unique_ints(column)
        else:
            values, rank = np.unique(column, return_inverse=True)
        if span * len(values) >= 2**62:
            return None
        key = key * len(values) + rank.reshape(-1)
        span *= len(values)
    if table_only and span >= 4 * len(a) + 1024:
        return None
    _, first, inverse = _unique_ints(key, return_index=True)
    return first, inverse


_HASH_MULTIPLIER = np.uint64(0x9E3779B97F4A7C15)


def _hashed_rows(a):
    """(first, inverse) of unique_rows from one sort of a 64-bit hash of each row's values
    (-0.0 taken as 0.0; integers up to 2^53), the distinct rows then ranked in lexicographic
    order; None when two different rows share a hash (then the caller ranks columns)."""
    code = np.zeros(len(a), np.uint64)
    with np.errstate(over="ignore"):
        for column in np.asarray(a, np.float64).T:
            code ^= (column + 0.0).view(np.uint64)  # + 0.0: -0.0 becomes 0.0
            code *= _HASH_MULTIPLIER
            code ^= code >> np.uint64(29)
    order = np.argsort(code)
    ranked = code[order]
    new = np.ones(len(a), bool)
    new[1:] = ranked[1:] != ranked[:-1]
    inverse = np.empty(len(a), np.int64)
    inverse[order] = np.cumsum(new) - 1
    first = np.full(int(new.sum()), len(a), np.int64)
    np.minimum.at(first, inverse, np.arange(len(a)))
    distinct = a[first]
    if not (distinct[inverse] == a).all():
        return None
    order = np.lexsort(distinct.T[::-1])
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return first[order], rank[inverse]


def _chain_drivers(table, band, samples, p_owner, twist, t, p_piece, joints, skeleton,
                   p_pivot, settings, share, face_owner, face_piece):
    """Drivers for points inside bands (module docstring). Points are grouped by owner, piece
    and the set of joints whose bands hold them, so each chain's structure is worked out once
    per group, not per point. Inside a group the fractions h are rounded (H_LEVELS) and the
    spread twist is sampled at `levels` values of t (piecewise-linear, as outside the bands),
    and equal drivers are shared; with levels=None, or the "bone" map (a pivot per point,
    p_pivot; None when quantised), every point is its own driver."""
    # Samples by point, then joint (one integer key: 3x faster than lexsort).
    order = np.argsort(samples.point * max(joints.count, 1) + samples.joint, kind="stable")
    s_point, s_joint = samples.point[order], samples.joint[order]
    s_h, s_hf, s_bend = samples.h[order], samples.h_face[order], samples.bend[order]
    starts = np.searchsorted(s_point, band)
    counts = np.searchsorted(s_point, band, side="right") - starts
    width = int(counts.max())
    # Each band point's samples in slots: their joints, and where they are in the sorted
    # samples (a group gathers its h, h_face and bend lever from there).
    slots = np.full((len(band), width), -1, dtype=np.int64)
    at = np.zeros((len(band), width), dtype=np.int64)
    for s in range(width):
        ok = np.flatnonzero(counts > s)
        at[ok, s] = starts[ok] + s
        slots[ok, s] = s_joint[at[ok, s]]
    anc = bandlib.ancestor_matrix(skeleton.parents)
    stretch = settings.bend_stretch > 0 and settings.band == "limb"
    child_depth = bone_depths(skeleton.parents)[joints.child]
    # The head joint of (piece, bone): the chain climbs through these.
    head_of = {}
    sel = joints.head_joint >= 0
    for pc, b, j in unique_rows(np.stack([face_piece[sel], face_owner[sel],
                                          joints.head_joint[sel]], 1))[0]:
        head_of[(int(pc), int(b))] = int(j)
    sig = np.concatenate([np.stack([p_owner[band], p_piece[band], twist[band]], 1), slots], 1)
    groups, inverse = unique_rows(sig)
    members = bandlib.groups(inverse, len(groups))
    for g, row in enumerate(groups):  # per group of points sharing a chain, not per point
        o, pc, tw = int(row[0]), int(row[1]), bool(row[2])
        js = [int(x) for x in row[3:] if x >= 0]
        idx = members[g]
        col = {int(j): (s_h[at[idx, s]], s_hf[at[idx, s]], s_bend[at[idx, s]])
               for s, j in enumerate(row[3:]) if j >= 0}
        pts = band[idx]
        n = len(pts)
        # The chain climbs from the owner along its effective parents to the parent of the
        # root-most joint whose band holds the point; joints in between are whole (h = 1).
        on_path = [j for j in js if anc[o, joints.child[j]]]
        path = []
        if on_path:
            top = min(on_path, key=lambda j: child_depth[j])
            j = head_of.get((pc, o), -1)
            while j >= 0:
                path.append(j)
                if j == top:
                    break
                j = head_of.get((pc, int(joints.parent[j])), -1)
            path.reverse()
        others = sorted((j for j in js if j not in path), key=lambda j: child_depth[j])
        whole = (np.ones(n), np.ones(n), np.zeros((n, 4)))
        # The twist τ after each step, in units of its joint's φ (twist_shares): 1 past the
        # child's bone; on the owner's head joint its share plus the rest turned in along the
        # bone; on the owner's tail joint its share turned in along the bone.
        tail = [j for j in others if joints.parent[j] == o and share[j] > 0]
        plan = [(j, *col.get(j, whole),
                 (share[j] + (1.0 - share[j]) * t[pts] if joints.child[j] == o
                  else np.ones(n)) if tw else np.zeros(n))
                for j in path]
        plan += [(j, *col[j], share[j] * t[pts] if j in tail else np.zeros(n)) for j in others]
        if path:
            base, base_joint, base_twist = int(joints.parent[path[0]]), -1, np.zeros(n)
        else:
            base = o
            base_joint = head_of.get((pc, o), -1) if tw else -1
            base_twist = (1.0 - share[base_joint]) * (t[pts] - 1.0) if base_joint >= 0 \
                else np.zeros(n)
        js_arr = np.array([j for j, *_ in plan], np.int64)
        hf = _stacked([hf for _, _, hf, _, _ in plan], n)
        if stretch:
            bend = np.stack([b for _, _, _, b, _ in plan], axis=1).reshape(n, -1, 4)
        tau = _stacked([tau for _, _, _, _, tau in plan], n)
        exact = settings.levels is None or settings.blend_map == "bone"
        if exact:
            h = _stacked([h for _, h, _, _, _ in plan], n)
            ids = table.add(np.full(n, base), np.full(n, base_joint), base_twist,
                            (np.tile(js_arr, (n, 1)), h, tau, hf), p_pivot[pts])
            table.link(pts, ids, np.ones(n))
            for s, j in enumerate(js_arr if stretch else ()):
                table.link_stretch(pts, ids, np.ones(n), np.full(n, j), bend[:, s])
            continue
        levels_h = H_LEVELS[settings.band]
        hf = np.round(hf * levels_h) / levels_h
        # Where the twist is spread, τ and the base's twist are linear in t: sample t.
        owner_step = np.array([joints.child[j] == o and tw for j in js_arr], bool)
        tail_step = np.isin(js_arr, tail)
        along = owner_step | tail_step
        spread = (tau[:, along] != 0).any(axis=1) | (base_twist != 0)
        t_pt = t[pts]
        if (tw or tail) and spread.any():
            grid = np.linspace(0.0, 1.0, settings.levels)
            pos = np.interp(t_pt, grid, np.arange(settings.levels))
            lo = np.minimum(np.floor(pos).astype(np.int64), settings.levels - 2)
            frac = np.where(spread, pos - lo, 0.0)
            sample = [np.where(spread, grid[lo], t_pt), np.where(spread, grid[lo + 1], t_pt)]
            weight = [1.0 - frac, frac]
        else:
            sample, weight = [t_pt], [np.ones(n)]
        keep_b = 1.0 - share[base_joint] if base_joint >= 0 else 0.0
        for ts, ws in zip(sample, weight, strict=True):
            tau_s = tau.copy()
            for s in np.nonzero(along)[0]:
                f = share[js_arr[s]]
                tau_s[:, s] = f + (1.0 - f) * ts if owner_step[s] else f * ts
            bt = keep_b * (ts - 1.0) if base_joint >= 0 else np.zeros(n)
            # Quantised steps turn by the face's fraction hf alone (chain_plan): drivers
            # that differ only in the points' own h are one.
            rows = np.concatenate([hf, tau_s, bt[:, None]], axis=1)
            uniq, first, back = unique_rows(rows, return_index=True)
            k = len(uniq)
            ids = table.add(np.full(k, base), np.full(k, base_joint), bt[first],
                            (np.tile(js_arr, (k, 1)), hf[first], tau_s[first], hf[first]))
            keep = ws > 0
            every = keep.all()
            linked = (pts, ids[back], ws) if every else (pts[keep], ids[back[keep]], ws[keep])
            table.link(*linked)
            for s, j in enumerate(js_arr if stretch else ()):
                table.link_stretch(*linked, np.full(len(linked[0]), j),
                                   bend[:, s] if every else bend[keep, s])


def _stacked(columns, n):
    """(n, len(columns)) from a list of (n,) arrays."""
    return np.stack(columns, axis=1) if columns else np.zeros((n, 0))


def _power_slopes(n_powers, power_h_face, pairs, slope, step_joint, step_power):
    """(G,) the mean h' of the band points each power turns (_widenings): over the points of
    the (driver, joint) pairs whose driver takes the power at that joint, `slope` the pairs'
    sums of w h' and of w; step_joint and step_power (K, S) the drivers' steps and the power
    each takes (chain_plan). 0 where no band point takes it, and at h_face 0 or 1 (the
    joint's identity or whole map, also the step of points past the band; every step of
    blend_map "bone", whose h_face places its pivot on one side)."""
    out = np.zeros(n_powers)
    if not len(pairs) or not n_powers:
        return out
    drv, jnt = pairs[:, 0], pairs[:, 1]
    at = step_joint[drv] == jnt[:, None]  # none: the step at h = 0 was dropped (an identity)
    on = at.any(axis=1)
    power = step_power[drv, np.argmax(at, axis=1)][on]
    total = np.bincount(power, slope[on, 0], n_powers)
    weight = np.bincount(power, slope[on, 1], n_powers)
    inner = (power_h_face > 0) & (power_h_face < 1)
    return np.where(inner, total / np.maximum(weight, 1e-300), 0.0)


def joint_twists(skeleton, transforms, parent, child):
    """Twist angle of each joint's child about its rest axis relative to the joint's parent."""
    # The rotations of the joints' bones only (a hand's 11 joints use 12 of RobotExpressive's
    # 43 bones: 148 -> 60 us).
    used, back = np.unique(np.concatenate([parent, child]), return_inverse=True)
    rot, _ = polar(transforms[used, :, :3])
    rel = np.swapaxes(rot[back[:len(parent)]], 1, 2) @ rot[back[len(parent):]]
    return twist_angle(quat_from_matrix(rel), skeleton.axes[child])


def _affine(linear, translation):
    out = np.zeros(linear.shape[:-2] + (4, 4))
    out[..., :3, :3] = linear
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def _twist_about(skeleton, bone, angle):
    """(k, 4, 4) rotations by `angle` about each bone's rest axis through its rest head."""
    r = axis_angle_matrix(skeleton.axes[bone], angle)
    head = skeleton.heads[bone]
    return _affine(r, head - np.einsum("kij,kj->ki", r, head))


@dataclass(frozen=True)
class ChainPlan:
    """How a frame evaluates the driver chains (DESIGN.md §1.3): a chain is its base's map
    times its steps' maps, each taken from small per-frame tables of distinct factors, and
    chains that share a prefix share its product (a trie, one level per step)."""

    base_owner: np.ndarray  # (B,) distinct bases: bone (-1: the rest shape), twist joint
    base_joint: np.ndarray  # (B,) and fraction of its twist (Drivers.base_*)
    base_twist: np.ndarray  # (B,)
    power_joint: np.ndarray  # (G,) distinct joint maps raised to a fraction: the joint,
    power_h: np.ndarray  # (G,) the fractions h and h_face and the pivot (_step_factors)
    power_h_face: np.ndarray  # (G,)
    power_pivot: np.ndarray  # (G, 3)
    twist_joint: np.ndarray  # (W,) distinct child twists Tw_c(τ φ): the joint, τ
    twist_tau: np.ndarray  # (W,)
    step_power: np.ndarray  # (F,) distinct steps: the power times the twist (-1: none)
    step_twist: np.ndarray  # (F,)
    level_parent: tuple  # per step s, the trie's new nodes: the prefix node they extend
    level_step: tuple  # and the step they apply (nodes 0..B-1 are the bases)
    chain_node: np.ndarray  # (K,) the node of each chain
    power_slope: np.ndarray = None  # (G,) the mean h' of each power's band points (_widenings)

    @property
    def nodes(self):
        return len(self.base_owner) + sum(len(p) for p in self.level_parent)


def chain_plan(owner, base_joint, base_twist, step_joint, step_h, step_twist, step_h_face,
               pivot, quantised):
    """The ChainPlan of K chains (Drivers' arrays, steps packed to the front), and (K, S) the
    power each step takes (-1: no step). Quantised steps ("face"/"joint" with levels) turn
    by h_face alone about the joint, so h := h_face and the pivot does not matter
    (_step_factors)."""
    _, first, chain_base = unique_rows(np.stack([owner, base_joint, base_twist], axis=1),
                                       return_index=True)
    on = step_joint >= 0
    joint, h, hf, tau = step_joint[on], (step_h_face if quantised else step_h)[on], \
        step_h_face[on], step_twist[on]
    pivot = np.zeros_like(pivot) if quantised else pivot
    q = np.broadcast_to(pivot[:, None], on.shape + (3,))[on]
    _, power_first, power = unique_rows(np.column_stack([joint, h, hf, q]), return_index=True)
    turn = tau != 0
    twist = np.full(len(joint), -1, np.int64)
    _, twist_first, twist[turn] = unique_rows(np.stack([joint[turn], tau[turn]], axis=1),
                                              return_index=True)
    twist_first = np.nonzero(turn)[0][twist_first]
    steps, factor_on = unique_rows(np.stack([power, twist], axis=1))
    factor = np.full(on.shape, -1, np.int64)
    factor[on] = factor_on
    step_power = np.full(on.shape, -1, np.int64)
    step_power[on] = power
    node = chain_base.copy()
    start = len(first)
    parents, level_steps = [], []
    for s in range(on.shape[1]):  # steps are packed to the front
        live = np.nonzero(factor[:, s] >= 0)[0]
        if not len(live):
            break
        links, back = unique_rows(np.stack([node[live], factor[live, s]], axis=1))
        parents.append(links[:, 0])
        level_steps.append(links[:, 1])
        node[live] = start + back
        start += len(links)
    return ChainPlan(owner[first], base_joint[first], base_twist[first],
                     joint[power_first], h[power_first], hf[power_first], q[power_first],
                     joint[twist_first], tau[twist_first], steps[:, 0], steps[:, 1],
                     tuple(parents), tuple(level_steps), node), step_power


def driver_transforms(skeleton, transforms, drivers, settings):
    """For one pose: the (K, 3, 4) map of every driver chain (module docstring) and the bend
    stretch of the (driver D, joint j) pairs as (E, 3) vectors M_D d_j and (J, 4) coefficients
    c_j = (2αμ_j, −αΔ_j n_j) (_bend_parameters): the pair's 4 vector terms are c_jk M_D d_j
    (_DriverTable._stretch_terms). With bend_volume the band steps also widen the limb
    (_widenings)."""
    plan = drivers.plan
    bones = _affine(transforms[:, :, :3], transforms[:, :, 3])
    jp, jc = drivers.joint_parent, drivers.joint_child
    twist = settings.twist and not settings.is_plain and len(jc)
    phi = joint_twists(skeleton, transforms, jp, jc) if twist else np.zeros(len(jc))
    # The trie's nodes as (3, 4, nodes): products of affine maps over the last axis are a few
    # vectorised multiply-adds there, about 3x cheaper than np.matmul on stacks of 4x4.
    base = np.empty((len(plan.base_owner), 4, 4))
    base[:] = np.eye(4)
    owned = plan.base_owner >= 0
    base[owned] = bones[plan.base_owner[owned]]
    tw = plan.base_joint >= 0
    if tw.any():
        bj = plan.base_joint[tw]
        base[tw] = base[tw] @ _twist_about(skeleton, jc[bj], plan.base_twist[tw] * phi[bj])
    coef = np.zeros((len(jc), 4))
    nodes = np.empty((3, 4, plan.nodes))
    nodes[:, :, :len(base)] = base[:, :3].transpose(1, 2, 0)
    if len(jc) and (len(plan.step_power) or drivers.stretch_terms):
        g = _relative_maps(skeleton, bones, jp, jc, phi)
        g_rot, g_stretch = polar(g[:, :3, :3])
        g_quat = quat_from_matrix(g_rot)
        if drivers.stretch_terms:
            coef = _stretch_coefficients(settings, g_quat, drivers)
    # The limb's rest direction d_j at each joint (the bend stretch's and widening's axis).
    limb = bandlib.limb_direction(skeleton, jp, jc) if drivers.stretch_terms else None
    if len(plan.step_power):
        widen = _widenings(skeleton, plan, settings, jc, limb, coef) \
            if drivers.stretch_terms and settings.bend_volume > 0 else None
        steps = _step_factors(skeleton, plan, settings, jc, g, g_quat, g_stretch, phi, widen)
        start = len(plan.base_owner)
        for parent, step in zip(plan.level_parent, plan.level_step, strict=True):
            _compose(np.take(nodes, parent, axis=2), np.take(steps, step, axis=2),
                     nodes[:, :, start:start + len(parent)])
            start += len(parent)
    chains = np.take(nodes, plan.chain_node, axis=2)  # (3, 4, K)
    if not drivers.stretch_terms:
        return chains.transpose(2, 0, 1), np.zeros((0, 3)), np.zeros((len(jc), 4))
    return chains.transpose(2, 0, 1), _stretched_axes(drivers, chains, limb), coef


def _relative_maps(skeleton, bones, jp, jc, phi):
    """(J, 4, 4) G_j = F_a^-1 F_c Tw_c(-φ): each joint's relative map without the child's own
    twist. Where the parent is scaled to zero (a part hidden by its bone's scale) G_j is the
    identity: its band faces then collapse with the parent, as the Armature modifier's do."""
    g = np.tile(np.eye(4), (len(jp), 1, 1))
    live = invertible(bones[jp])
    if live.any():
        g[live] = inverse_of_invertible(bones[jp[live]]) @ bones[jc[live]] @ \
            _twist_about(skeleton, jc[live], -phi[live])
    return g


def _compose(a, b, out):
    """out = a ∘ b for affine maps held as (3, 4, k): the rows of a's linear part times b,
    plus a's translation."""
    np.multiply(a[:, 0, None], b[None, 0], out=out)
    out += a[:, 1, None] * b[None, 1]
    out += a[:, 2, None] * b[None, 2]
    out[:, 3] += a[:, 3]


def _step_factors(skeleton, plan, settings, jc, g, g_quat, g_stretch, phi, widen=None):
    """(3, 4, F) the map of each distinct step (ChainPlan; the layout of _compose): the joint's
    G_j raised to the fraction h, then the child's spread twist Tw_c(τ φ_c). widen: (G, 3, 3)
    and (G, 3), the linear part w and fixed point J of each power's widening x + w (x − J)
    (_widenings), applied before the power."""
    j, h, hf, q = plan.power_joint, plan.power_h, plan.power_h_face, plan.power_pivot
    joint = skeleton.heads[jc]
    moved = np.einsum("kij,kj->ki", g[:, :3, :3], joint) + g[:, :3, 3] - joint
    p = joint[j]
    lin = _fraction(g_quat[j], g_stretch[j], h)
    # The point turns with its own fraction about the driver's pivot q, which the fraction hf
    # places: S(x) = L_h (x - q) + G^hf(q), G^hf(q) = L_hf (q - p_j) + p_j + hf d_j. At
    # h = hf this is G^h itself ("face", "joint"; quantised, q = 0); "bone": q on the
    # owner's bone, hf 0 or 1 (the bone's own side).
    lin_f = _fraction(g_quat[j], g_stretch[j], hf) if settings.blend_map == "bone" else lin
    placed = np.einsum("kij,kj->ki", lin_f, q - p) + p + hf[:, None] * moved[j]
    placed -= np.einsum("kij,kj->ki", lin, q)
    if widen is not None:  # S ∘ W: L (x + w (x − J)) + t
        lw = lin @ widen[0]
        placed -= np.einsum("kij,kj->ki", lw, widen[1])
        lin = lin + lw
    power = np.empty((3, 4, len(j)))
    power[:, :3] = lin.transpose(1, 2, 0)
    power[:, 3] = placed.T
    step = np.take(power, plan.step_power, axis=2)
    turn = np.nonzero(plan.step_twist >= 0)[0]
    if len(turn):
        jt = plan.twist_joint
        twist = _twist_about(skeleton, jc[jt], plan.twist_tau * phi[jt])[:, :3]
        twist = np.take(twist.transpose(1, 2, 0), plan.step_twist[turn], axis=2)
        turned = np.empty((3, 4, len(turn)))
        _compose(step[:, :, turn], twist, turned)
        step[:, :, turn] = turned
    return step


BEND_QUADRATURE = 64


def _bend_parameters(quat):
    """Per joint (Δ, axis n, μ) of its relative rotation: the bend angle, its axis and the
    neutral axis' stretch weight μ that makes the band's chord the corner's (a bent beam:
    a fibre at y toward the inside stretches by λ − y dθ/ds; with λ(u) = 1 + 2μ h'(u) over
    u in [-1, 1], ∫λ cos(Δ(h − 1/2)) du = 2 cos(Δ/2), so μ = (2 cos(Δ/2) − C0) / (4 sin(Δ/2)
    / Δ), C0 = ∫ cos(Δ(h(u) − 1/2)) du for the band profile h of bands.profile)."""
    xyz = quat[:, 1:] * np.where(quat[:, :1] < 0, -1.0, 1.0)
    sin_half = np.linalg.norm(xyz, axis=1)
    angle = 2.0 * np.arctan2(sin_half, np.abs(quat[:, 0]))
    axis = xyz / np.maximum(sin_half, 1e-12)[:, None]
    u = -1.0 + 2.0 * (np.arange(BEND_QUADRATURE) + 0.5) / BEND_QUADRATURE
    c0 = 2.0 * np.cos(angle[:, None] * (bandlib.profile(u)[None, :] - 0.5)).mean(axis=1)
    c1 = np.where(angle > 1e-6, 4.0 * np.sin(0.5 * angle) / np.maximum(angle, 1e-12), 2.0)
    mu = (2.0 * np.cos(0.5 * angle) - c0) / c1
    return angle, axis, mu


def stretch_axes(skeleton, drivers):
    """(E, 3) the limb's rest direction d_j of each (driver, joint) pair and (E,) d_j · J_j,
    J_j the joint: the pair's stretch moves a point x by (d·x − d·J) times its vectors."""
    j = drivers.stretch_joint
    d = bandlib.limb_direction(skeleton, drivers.joint_parent[j], drivers.joint_child[j])
    return d, (d * skeleton.heads[drivers.joint_child[j]]).sum(axis=1)


def _stretched_axes(drivers, chains, limb):
    """(E, 3) M_D d_j of each (driver D, joint j) pair, d_j the limb's rest direction (limb,
    (J, 3)); chains the drivers' maps as (3, 4, K)."""
    d = np.ascontiguousarray(limb.T).take(drivers.stretch_joint, axis=1)  # (3, E)
    source = drivers.stretch_source
    out = np.empty((len(source), 3))
    term = np.empty(len(source))
    for i in range(3):  # row by row on contiguous (E,) vectors (37k: 0.65 -> 0.45 ms)
        row = chains[i]
        np.multiply(row[0].take(source), d[0], out=term)
        out[:, i] = term
        for c in (1, 2):
            np.multiply(row[c].take(source), d[c], out=term)
            out[:, i] += term
    return out


# The least a band face may shrink along the limb (_stretch_share). Measured with bench --quality
# and the real-character test (README, "Defaults and why"): 0.3 / 0.35 / 0.45 / 0.55 win
# 37 / 37 / 38 / 39 of the 40 rows, 0.35 with less distortion than 0.3 on 22 rows and more on
# none; the test character's pieces land 1.39 / 1.64 / 2.38% of its size from Blender's result
# (0.4: 2.01%), and the test allows 2%.
SQUEEZE_FLOOR = 0.35
# The least the faces two joints' bands share may shrink, both squeezes added (a short bone
# between two bent joints: a finger's phalanges, an ankle). Measured with bench --quality and
# its hand (README, Defaults and why): 0.35 / 0.5 / 0.6 / 0.7 / 0.8 / 1 (no stretch there) win
# 42 / 43 / 44 / 44 / 44 / 44 of 46 rows; a thumb curled 90° at each joint crossed itself in
# 53 face pairs at 0.35 (DQS 9), 21 at 0.5, none from 0.6; limb ends land further off their
# bones as it rises (mean 2.0 / 2.1 / 2.2 / 2.3 / 2.4 / 2.6%). 0.7: a step past the least.
OVERLAP_SQUEEZE_FLOOR = 0.7


def _stretch_share(alpha, angle, mu, limits, overlap_joints=None, overlap_limits=None):
    """(J,) the bend stretch's share per joint this frame: `alpha`, less where the band's
    most squeezed face would shrink along the limb below SQUEEZE_FLOOR (σ = 1 + α h'(2μ − Δ n·l)
    >= 1 + α (2μ max h' − Δ max h'|l|)): a bend too strong for its band then rounds instead of
    turning the inside of the bend inside out. (Capping only the bending term, −Δ n·l, lost
    volume: the tube at 135° kept 0.64.) Where two joints' bands share points (both ends of a
    short bone), their squeezes add up there: both shares shrink until the sum keeps
    OVERLAP_SQUEEZE_FLOOR (a curled finger folded 28 edges without this, a curled thumb
    crossed itself with the single floor)."""
    def worst(j, slope, lever):  # the most squeeze per unit share: 2μ max h' − Δ max h'|l|
        return 2.0 * mu[j] * slope - angle[j] * lever  # <= 0

    every = worst(slice(None), limits[:, 0], limits[:, 1])
    cap = np.where(every < 0, (1.0 - SQUEEZE_FLOOR) / np.maximum(-every, 1e-12), np.inf)
    share = np.minimum(alpha, cap)
    if overlap_joints is None or not len(overlap_joints):
        return share
    a, b = overlap_joints[:, 0], overlap_joints[:, 1]
    squeeze = share[a] * worst(a, overlap_limits[:, 0], overlap_limits[:, 1]) \
        + share[b] * worst(b, overlap_limits[:, 2], overlap_limits[:, 3])
    scale = np.where(squeeze < -(1.0 - OVERLAP_SQUEEZE_FLOOR),
                     (1.0 - OVERLAP_SQUEEZE_FLOOR) / np.maximum(-squeeze, 1e-12), 1.0)
    joint_scale = np.ones(len(share))
    np.minimum.at(joint_scale, a, scale)
    np.minimum.at(joint_scale, b, scale)
    return share * joint_scale


def _stretch_coefficients(settings, g_quat, drivers):
    """(J, 4) each joint's c_j = (2αμ_j, −αΔ_j n_j) (driver_transforms), α the share of
    _stretch_share."""
    angle, axis, mu = _bend_parameters(g_quat)
    share = _stretch_share(settings.bend_stretch, angle, mu, drivers.stretch_limits,
                           drivers.overlap_joints, drivers.overlap_limits)
    return share[:, None] * np.concatenate([2.0 * mu[:, None], -angle[:, None] * axis], axis=1)


def _widenings(skeleton, plan, settings, jc, limb, coef):
    """(G, 3, 3), (G, 3): each power's widening x + q P_j (x − J_j) of the limb's cross-
    section (P_j = I − d_j d_j^T, d_j the limb's rest direction, J_j the joint) by 1 + q =
    σ^(-γ/2), γ = bend_volume, σ = 1 + 2αμ_j h' the band's stretch along the limb at the
    power's points (c_j0 = 2αμ_j; h' their mean, _power_slopes; limb (J, 3) the d_j). At
    γ = 1 the cross-section's area grows by 1/σ as the band shortens by σ: its volume is kept
    (DESIGN.md §1.2). The bending part (−αΔ n·l, odd across the limb) changes no volume and is
    not widened. Applied
    right of the power (_step_factors; for a chain's last step in rest space, for an earlier
    one in the frame its joint's parent side moves in): no term of θ, nothing per driver."""
    j = plan.power_joint
    sigma = np.maximum(1.0 + coef[j, 0] * plan.power_slope, SQUEEZE_FLOOR)
    q = sigma ** (-0.5 * settings.bend_volume) - 1.0
    d = limb[j]
    w = q[:, None, None] * (np.eye(3) - d[:, :, None] * d[:, None, :])
    return w, skeleton.heads[jc][j]


def _fraction(quat, stretch, h):
    """The linear part of a joint's relative map raised to h: rotation slerped from the
    identity, stretch interpolated from I."""
    rot = matrix_from_quat(slerp(np.array([1.0, 0.0, 0.0, 0.0]), quat, h))
    return rot @ (np.eye(3) + h[:, None, None] * (stretch - np.eye(3)))
