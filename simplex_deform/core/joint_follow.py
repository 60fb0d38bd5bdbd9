"""Joint Follow: each joint's cross-section pulled toward where the rig's bent limb passes, and
each anchored piece placed by its joints rather than by its anchor vertex alone (README,
"Joint Follow").

The anchored energy integrates the faces' rotations from one anchor vertex per piece
(deformer.py), so a band that rounds a bend carries the rest of the limb off its bones, and
along a chain the errors add up (the stocky biped sitting: its legs one S, 9.6% of its size
off). Here each joint (a, c) of a piece has a *slab*: the area-weighted mean of the piece's
vertices of a's and c's faces within SLAB limb radii of the joint's plane (and REACH radii of
the limb's axis), c_k(x) = Σ_v s_kv x_v, linear in the positions. Its target p_k is where the
band's bent beam (targets._bend_parameters, with the frame's share of the stretch) puts the
limb's centreline at the joint's plane, from the two bones' maps: a bend of Δ over a band of
half-width w, from J − w d on the parent,

    p_k = ½ (A(c⁰_k) + C(c⁰_k)) + w (X e_⊥ + Y e_a),
    X = ∫_{-1}^{0} λ(u) sin(Δ h(u)) du,   Y = ∫_{-1}^{0} λ(u) cos(Δ h(u)) du − 1,

with λ = 1 + 2αμ h' the band's stretch along the limb, e_a the parent's posed limb direction
and e_⊥ the child's, made orthogonal to it. The root region of each anchored piece (its
anchor's bone, weighted by the bone follow term's (1 − depth)²) is one more slab, at its
bone's map. The energy gains

    Σ_k (f / s_k) ‖c_k(x) − p_k‖²,   s_k = c_k K_ff⁻¹ c_kᵀ (the slab's compliance),

f the user's Joint Follow, so each slab is pulled alike whatever its size. Its minimiser is
a low-rank correction of the frame's solution x⁰ (Woodbury): with Z = K_ff⁻¹ Cᵀ and
S = C Z + diag(s)/f, an anchored piece first moves by the translation t its slabs ask for (the
energy is blind to it: the anchor only fixed the gauge), t = (Tᵀ S⁻¹ T)⁻¹ Tᵀ S⁻¹ r, r = p − C x⁰,
then x_f += Z S⁻¹ (r − T t). Held by the anchor alone, a slab's pull made a spike at the
anchor (the long-necked bird's neck S: 2 fold-overs). Nothing is refactorised: the bind
solves once per slab, and a frame adds C x (sparse) and one (n, k) product, the translation
folded into it.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .bands import groups, limb_direction, profile, profile_slope
from .mesh import triangle_areas

# The extension's default (README, "Joint Follow"): of 0.1 / 0.3 / 0.5 / 1 / 3 over the quality
# bench's 71 rows, 0.1-0.5 win 67 (0 wins 66) and 1 loses the Rigify human's arms on distortion;
# 0.3 is a step inside.
DEFAULT_JOINT_FOLLOW = 0.3
SLAB = 0.5  # a slab's half-thickness about the joint's plane, in limb radii
REACH = 2.0  # how far from the limb's axis a slab reaches, in limb radii
QUADRATURE = 64  # points on u in (-1, 0) for the beam's X and Y
MIN_SLAB_VERTICES = 6  # fewer: no slab (a joint sunk inside a body with nothing near it)


@dataclass(frozen=True)
class Slabs:
    """k slabs: (k, n) weights on the vertices (rows sum to 1), the bones whose maps place
    each target (parent == child: a root region, at that bone's map), the joint of each
    (-1: a root region), its connected piece and its rest centroid."""

    weights: sp.csr_matrix
    parent: np.ndarray
    child: np.ndarray
    joint: np.ndarray
    piece: np.ndarray
    centroid: np.ndarray

    @property
    def count(self):
        return len(self.parent)

    def take(self, keep):
        """The slabs where `keep` (k,) is True."""
        return Slabs(self.weights[keep], self.parent[keep], self.child[keep], self.joint[keep],
                     self.piece[keep], self.centroid[keep])


def joint_slabs(rest, triangles, owner, piece, skeleton, joint_parent, joint_child, radius,
                anchors=(), root_weights=None):
    """The slabs of every joint of every piece that spans it (module docstring), then one per
    anchor: the anchor's bone's faces in its piece, each vertex weighted by its faces' areas
    times root_weights (per triangle; the bone follow term's (1 − depth)², 0 inside a band).
    piece (triangles,) the connected piece of each triangle; radius (J,) each joint's limb
    radius (bands.limb_bands; 0: no band)."""
    n = len(rest)
    area = triangle_areas(rest, triangles)
    by_owner = groups(owner, skeleton.count)
    rows = []  # (vertices, weights, parent, child, joint, piece)

    def add(faces, vertex_filter, face_weight, a, c, j, pieces):
        for p in pieces:
            f = faces[piece[faces] == p]
            mass = np.bincount(triangles[f].ravel(), np.repeat(face_weight(f) / 3.0, 3),
                               minlength=n)
            v = np.nonzero(mass > 0)[0]
            keep, kernel = vertex_filter(v)
            v = v[keep]
            if len(v) < MIN_SLAB_VERTICES:
                continue
            w = mass[v] * kernel
            if w.sum() <= 0:
                continue
            rows.append((v, w / w.sum(), a, c, j, p))

    for j, (a, c) in enumerate(zip(joint_parent, joint_child, strict=True)):
        if radius[j] <= 0:
            continue
        joint = skeleton.heads[c]
        d = limb_direction(skeleton, np.array([a]), np.array([c]))[0]
        half = SLAB * radius[j]

        def near_plane(v, joint=joint, d=d, half=half, limit=REACH * radius[j]):
            rel = rest[v] - joint
            s = rel @ d
            radial = np.linalg.norm(rel - s[:, None] * d, axis=1)
            keep = (np.abs(s) < half) & (radial < limit)
            return keep, (1.0 - (s[keep] / half) ** 2) ** 2

        # Only a piece that spans the joint: one holding both bones' faces.
        spans = np.intersect1d(piece[by_owner[a]], piece[by_owner[c]])
        add(np.concatenate([by_owner[a], by_owner[c]]), near_plane, area.take, a, c, j, spans)
    if root_weights is not None:
        weight = area * root_weights
        for face in _first_owned_faces(triangles, owner, anchors):
            if face < 0:
                continue
            bone = owner[face]
            faces = by_owner[bone]
            faces = faces[(piece[faces] == piece[face]) & (weight[faces] > 0)]
            if len(faces):
                add(faces, lambda v: (np.ones(len(v), bool), 1.0), weight.take, bone, bone, -1,
                    [piece[face]])
    if not rows:
        return None
    v, w, a, c, j, p = zip(*rows, strict=True)
    count = np.array([len(x) for x in v])
    weights = sp.csr_matrix((np.concatenate(w), np.concatenate(v),
                             np.concatenate([[0], np.cumsum(count)])), shape=(len(rows), n))
    return Slabs(weights, np.array(a), np.array(c), np.array(j), np.array(p),
                 weights @ rest)


def _first_owned_faces(triangles, owner, vertices):
    """(k,) each vertex's lowest-numbered incident face that has an owner (-1: none), from
    one pass over the owned faces."""
    vertices = np.asarray(vertices, np.int64)
    slot = np.full(int(triangles.max(initial=-1)) + 1, -1, np.int64)
    slot[vertices] = np.arange(len(vertices))
    owned = np.nonzero(owner >= 0)[0]
    hit = slot[triangles[owned]]  # (owned, 3): which of the vertices each corner is
    on = hit >= 0
    first = np.full(len(vertices), len(owner), np.int64)
    np.minimum.at(first, hit[on], np.broadcast_to(owned[:, None], hit.shape)[on])
    return np.where(first < len(owner), first, -1)


def beam_offsets(angle, stretch):
    """(k, 2) X and Y of the module docstring: the bent band's centreline at the joint's plane
    from the band's parent-side edge, per unit half-width, for bends of `angle` and the
    band's stretch 2αμ (`stretch`, targets' c_j0)."""
    u = -1.0 + (np.arange(QUADRATURE) + 0.5) / QUADRATURE
    h, slope = profile(u), profile_slope(u)
    along = 1.0 + stretch[:, None] * slope
    turn = angle[:, None] * h
    return np.stack([(along * np.sin(turn)).mean(axis=1),
                     (along * np.cos(turn)).mean(axis=1) - 1.0], axis=1)


class JointFollow:
    """The bound correction (module docstring) of one SimplexDeformer."""

    def __init__(self, slabs, follow, skeleton, width, free, solve_free, gauge_pieces,
                 vertex_piece):
        self.slabs = slabs
        on_joint = slabs.joint >= 0
        self.direction = np.zeros((slabs.count, 3))
        self.direction[on_joint] = limb_direction(skeleton, slabs.parent[on_joint],
                                                  slabs.child[on_joint])
        self.width = np.where(on_joint, width[np.maximum(slabs.joint, 0)], 0.0)
        c_free = slabs.weights[:, free]
        z = solve_free(c_free.T.toarray())  # (free, k)
        s = np.asarray(c_free @ z)
        s = 0.5 * (s + s.T)
        s[np.diag_indices_from(s)] *= 1.0 + 1.0 / follow
        s_inv = np.linalg.inv(s)
        # The translation each anchored piece takes, t = M r with M = (TᵀS⁻¹T)⁻¹TᵀS⁻¹, and the
        # pull after it, Z S⁻¹ (r − T t), as one (n, k) map of the slabs' misfit r: a frame
        # adds G r (no scatter: at 37k vertices 0.6 ms, against 4 ms indexing the free and the
        # moved vertices).
        gauge = np.asarray(gauge_pieces, np.int64)
        t = (slabs.piece[:, None] == gauge[None, :]).astype(np.float64)
        has = t.any(axis=0)
        gauge, t = gauge[has], t[:, has]
        n = len(vertex_piece)
        pull = np.zeros((n, slabs.count))
        pull[free] = z @ s_inv
        self.correction = pull
        if len(gauge):
            m = np.linalg.solve(t.T @ s_inv @ t, t.T @ s_inv)  # (g, k)
            lookup = np.full(int(vertex_piece.max()) + 1, -1, np.int64)
            lookup[gauge] = np.arange(len(gauge))
            moved = lookup[vertex_piece]
            self.correction = pull - pull @ (t @ m)
            self.correction[moved >= 0] += m[moved[moved >= 0]]
        self.used = np.union1d(slabs.parent, slabs.child)

    def targets(self, bones, stretch):
        """(k, 3) the slabs' targets for bone maps (B, 3, 4) and each joint's band stretch
        2αμ (J,) this frame."""
        sl = self.slabs
        a, c = bones[sl.parent], bones[sl.child]
        x0 = sl.centroid
        out = 0.5 * (np.einsum("kij,kj->ki", a[:, :, :3] + c[:, :, :3], x0) + a[:, :, 3] +
                     c[:, :, 3])
        e_a = np.einsum("kij,kj->ki", a[:, :, :3], self.direction)
        e_c = np.einsum("kij,kj->ki", c[:, :, :3], self.direction)
        norm_a = np.linalg.norm(e_a, axis=1)
        e_a /= np.maximum(norm_a, 1e-12)[:, None]
        across = e_c - (e_c * e_a).sum(axis=1)[:, None] * e_a
        size = np.linalg.norm(across, axis=1)
        angle = np.arctan2(size, (e_c * e_a).sum(axis=1))
        bent = (sl.joint >= 0) & (size > 1e-9 * np.maximum(norm_a, 1e-300))
        if bent.any():
            across = across[bent] / size[bent, None]
            xy = beam_offsets(angle[bent], stretch[sl.joint[bent]])
            # The band's length scales with its bones' (a stretchy parent's norm_a).
            w = (self.width * norm_a)[bent, None]
            out[bent] += w * (xy[:, :1] * across + xy[:, 1:] * e_a[bent])
        return out

    def apply(self, x, bones, stretch):
        """x (n, 3), the frame's solution, corrected in place; left as it is in a frame where a
        slab's bone is scaled to nothing (a part hidden that way collapses as the rig does:
        pulled at its joints, a tube's hidden end lay 1.6% of its size off the bone's head
        instead of 0.5%)."""
        used = bones[self.used, :, :3]
        if (np.abs(np.linalg.det(used)) < 1e-12 * np.abs(used).max(initial=1.0) ** 3).any():
            return x
        r = self.targets(bones, stretch) - self.slabs.weights @ x
        x += self.correction @ r
        return x
