"""Bones as rest segments, and their rest-to-pose transforms (DESIGN.md §1.2).

A bone transform is a (3, 4) affine map [M' | T'] from rest to posed space, in the mesh's local
coordinates: x_posed = M' @ x_rest + T'.
"""

from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError, SingularTransformError
from .rotations import axis_angle_matrix, minimal_rotation


@dataclass(frozen=True)
class Skeleton:
    """Rest segments of the deform bones: heads (B, 3), tails (B, 3), parents (B,), -1 = root."""

    heads: np.ndarray
    tails: np.ndarray
    parents: np.ndarray

    def __post_init__(self):
        heads = _finite_points(self.heads, "bone heads")
        tails = _finite_points(self.tails, "bone tails")
        parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        if not (len(heads) == len(tails) == len(parents)):
            raise InvalidInputError(
                f"bone heads, tails and parents disagree in count: "
                f"{len(heads)}, {len(tails)}, {len(parents)}"
            )
        if len(parents) and (parents.min() < -1 or parents.max() >= len(parents)):
            raise InvalidInputError("a bone's parent index is out of range (-1 means no parent)")
        if (parents == np.arange(len(parents))).any():
            raise InvalidInputError("a bone is its own parent")
        lengths = np.linalg.norm(tails - heads, axis=1)
        if (lengths <= 0).any():
            raise InvalidInputError(
                f"{int(np.count_nonzero(lengths <= 0))} bones have zero length (head = tail); "
                "give every bone a segment"
            )
        object.__setattr__(self, "heads", heads)
        object.__setattr__(self, "tails", tails)
        object.__setattr__(self, "parents", parents)
        # Read every frame, many times: computed once, read-only.
        axes = (tails - heads) / lengths[:, None]
        for name, value in (("_lengths", lengths), ("_axes", axes)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def count(self):
        return len(self.parents)

    @property
    def lengths(self):
        return self._lengths

    @property
    def axes(self):
        """Unit rest directions head -> tail."""
        return self._axes

    def scaled(self, factor):
        return Skeleton(self.heads * factor, self.tails * factor, self.parents)

    def connected_to_parent(self):
        """Bones whose head lies on their parent's tail (a joint the two share)."""
        p = self.parents
        has = p >= 0
        gap = np.full(self.count, np.inf)
        idx = np.nonzero(has)[0]
        gap[idx] = np.linalg.norm(self.heads[idx] - self.tails[p[idx]], axis=1)
        lengths = self.lengths
        tol = 1e-3 * (lengths + np.where(has, lengths[np.maximum(p, 0)], 0.0))
        return has & (gap <= tol)


def _finite_points(points, name):
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InvalidInputError(f"{name} must be a (B, 3) array, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise InvalidInputError(f"{name} hold NaN or infinite values")
    return a


def as_transforms(transforms, count, name="bone transforms"):
    """Validate (count, 3, 4) or (count, 4, 4) affine maps; return (count, 3, 4) float64."""
    a = np.asarray(transforms, dtype=np.float64)
    if a.ndim != 3 or a.shape[0] != count or a.shape[1] not in (3, 4) or a.shape[2] != 4:
        raise InvalidInputError(
            f"{name} must be a ({count}, 3, 4) or ({count}, 4, 4) array, got shape {a.shape}"
        )
    a = a[:, :3, :]
    if not np.isfinite(a).all():
        raise InvalidInputError(f"{name} hold NaN or infinite values")
    return np.ascontiguousarray(a)


def segment_transforms(skeleton, posed_heads, posed_tails, rolls=None, stretch=False):
    """Segment mode (the paper's): transforms from joint positions only.

    R' is the minimal rotation from the rest direction to the posed one, after an optional roll
    (radians) about the rest axis; with `stretch`, S' = I + (s-1) d d^T scales along the posed
    direction d by s = |posed| / |rest|. M' = S' R', and T' maps the rest head onto the posed head.
    """
    heads = _finite_points(posed_heads, "posed heads")
    tails = _finite_points(posed_tails, "posed tails")
    if len(heads) != skeleton.count or len(tails) != skeleton.count:
        raise InvalidInputError(f"segment mode needs {skeleton.count} posed heads and tails")
    posed_vec = tails - heads
    posed_len = np.linalg.norm(posed_vec, axis=1)
    if (posed_len <= 0).any():
        raise InvalidInputError("a posed bone has zero length (head = tail)")
    d = posed_vec / posed_len[:, None]
    rot = minimal_rotation(skeleton.axes, d)
    if rolls is not None:
        rolls = np.asarray(rolls, dtype=np.float64).reshape(skeleton.count)
        rot = rot @ axis_angle_matrix(skeleton.axes, rolls)
    m = rot
    if stretch:
        s = posed_len / skeleton.lengths
        m = (np.eye(3) + (s - 1)[:, None, None] * d[:, :, None] * d[:, None, :]) @ rot
    t = heads - np.einsum("bij,bj->bi", m, skeleton.heads)
    return np.concatenate([m, t[:, :, None]], axis=2)


def identity_transforms(count):
    return np.tile(np.eye(3, 4), (count, 1, 1))


def apply_transform(transform, points):
    """Apply one (3, 4) or (4, 4) affine map to points (n, 3)."""
    m = np.asarray(transform, dtype=np.float64)[:3]
    return np.asarray(points, dtype=np.float64) @ m[:, :3].T + m[:, 3]


def _cross(a, b):
    """Cross products over the last axis (np.cross's axis handling costs more than the
    arithmetic on the few matrices of a frame)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _keeps_volume(linear):
    """(...,) True where a 3x3 map keeps some volume: |det| against the product of its column
    lengths (1 for a rotation, 0 for a zero scale)."""
    lengths = np.prod(np.linalg.norm(linear, axis=-2), axis=-1)
    det = np.abs((linear[..., :, 0] * _cross(linear[..., :, 1], linear[..., :, 2])).sum(-1))
    return (det > 1e-12 * lengths) & (lengths > 0)


def invertible(matrices):
    """(...,) True where a (..., 4, 4) affine map can be inverted (check_invertible's test)."""
    m = np.asarray(matrices, dtype=np.float64)
    return np.isfinite(m).all(axis=(-2, -1)) & _keeps_volume(m[..., :3, :3])


def affine_inverse(matrices, what="a transform", fix="give it a non-zero scale on every axis"):
    """Inverses of (..., 4, 4) affine maps in closed form (adjugate of the linear part): far
    cheaper than LAPACK for many small matrices. Raises SingularTransformError for a map that
    cannot be inverted (check_invertible's test)."""
    return inverse_of_invertible(check_invertible(matrices, what, fix))


def inverse_of_invertible(m):
    """affine_inverse of maps already checked (invertible, check_invertible)."""
    a = m[..., :3, :3]
    c0 = _cross(a[..., 1, :], a[..., 2, :])
    c1 = _cross(a[..., 2, :], a[..., 0, :])
    c2 = _cross(a[..., 0, :], a[..., 1, :])
    det = (a[..., 0, :] * c0).sum(axis=-1)
    inv = np.stack([c0, c1, c2], axis=-1) / det[..., None, None]
    out = np.zeros(m.shape)
    out[..., :3, :3] = inv
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", inv, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def apply_transforms(transforms, points):
    """Apply each of (k, 3, 4) affine maps to its own point (k, 3)."""
    return np.einsum("kij,kj->ki", transforms[:, :, :3], points) + transforms[:, :, 3]


def segment_distance(points, head, tail):
    """Distance from each point (n, 3) to the segment head-tail."""
    axis = tail - head
    s = np.clip(((points - head) @ axis) / (axis @ axis), 0.0, 1.0)
    return np.linalg.norm(points - (head + s[:, None] * axis), axis=1)


def bone_depths(parents):
    """Number of ancestors of each bone (0 for roots)."""
    parents = np.asarray(parents)
    depth = np.zeros(len(parents), dtype=np.int64)
    for b in range(len(parents)):
        p, d = parents[b], 0
        while p >= 0 and d <= len(parents):
            p, d = parents[p], d + 1
        depth[b] = d
    return depth


def check_invertible(matrix, what, fix="give it a non-zero scale on every axis"):
    """Raise SingularTransformError unless the (..., 4, 4) affine `matrix` (of `what`, e.g. "the
    mesh object") can be inverted: each 3x3 part must keep some volume (|det| against the
    product of the column lengths, 1 for a rotation, 0 for a zero scale)."""
    m = np.asarray(matrix, dtype=np.float64)
    if not invertible(m).all():
        raise SingularTransformError(
            f"{what} is scaled to zero on an axis (or flattened by its parent), so its space "
            f"cannot be mapped to the others: {fix}")
    return m


def space_map(mesh_world, armature_world):
    """4x4 map from armature space to the mesh object's local space: W_mesh^-1 W_arm."""
    return space_maps(mesh_world, armature_world)[0]


def space_maps(mesh_world, armature_world):
    """(W_mesh^-1 W_arm, W_arm^-1 W_mesh): armature space to the mesh's and back, both world
    matrices checked and inverted at once (a frame's fixed cost per mesh)."""
    worlds = np.stack([np.asarray(mesh_world, dtype=np.float64),
                       np.asarray(armature_world, dtype=np.float64)])
    if not invertible(worlds).all():
        # Raises, naming the object; the armature first: a mesh parented to it is flattened
        # with it, and scaling the armature back mends both.
        check_invertible(worlds[1], "the armature object")
        check_invertible(worlds[0], "the mesh object")
    inverse = inverse_of_invertible(worlds)
    return inverse[0] @ worlds[1], inverse[1] @ worlds[0]


def rest_inverses(rest_matrices):
    """(B, 4, 4) matrix_local^-1 of every bone (once per bind: blender_transforms)."""
    return affine_inverse(rest_matrices, "a bone's rest matrix", "give the bone a length and roll")


def blender_transforms(pose_matrices, rest_inverse, armature_to_mesh, mesh_to_armature=None):
    """Blender mode (DESIGN.md §1.2): D_b = pose.matrix @ matrix_local^-1 in armature space,
    conjugated into the mesh's local space; rest_inverse from rest_inverses, the inverse map
    (space_maps) worked out when not given. Returns (B, 3, 4)."""
    m = np.asarray(armature_to_mesh, dtype=np.float64)
    back = affine_inverse(m) if mesh_to_armature is None else mesh_to_armature
    d = np.asarray(pose_matrices, float) @ rest_inverse
    return (m @ d @ back)[:, :3, :]


LEAF_SAMPLE = 20000  # points used to measure how far the mesh reaches beyond a leaf


def skeleton_from_joints(heads, tails, parents, points=None, active=None, tolerance=1e-3):
    """Bone segments from joint positions (DESIGN.md §1.4), for rigs whose tails are guesses.

    A bone keeps its tail where it reaches a child's head; otherwise its segment runs to the head
    of one child (the one continuing the parent's direction; for a root, the one with the largest
    subtree). A leaf covers the mesh part beyond its parent that is nearer to it than to any
    other bone: it points at that part's mean and reaches its 95th percentile (_leaf_segment).
    A bone whose children all sit on its head (a glTF root joint) has no segment of its own: it
    keeps its given tail and is marked inactive, as are bones the caller marks inactive (their
    joints give no direction). Returns (Skeleton, active (B,) bool). tolerance is relative to
    the skeleton size.
    """
    heads = _finite_points(heads, "bone heads")
    tails = _finite_points(tails, "bone tails")
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    count = len(parents)
    size = max(float(np.linalg.norm(np.ptp(np.vstack([heads, tails]), axis=0))), 1e-12)
    tol = tolerance * size
    children = [np.nonzero(parents == b)[0] for b in range(count)]
    subtree = np.ones(count, dtype=np.int64)
    for b in np.argsort(-bone_depths(parents), kind="stable"):  # leaves first
        if parents[b] >= 0:
            subtree[parents[b]] += subtree[b]
    new_tails = tails.copy()
    active = np.ones(count, bool) if active is None else np.asarray(active, bool).copy()
    given = active.copy()
    leaves = []
    reached = []  # per bone with a child apart from its head: its tail reaches one
    for b in range(count):
        kids = children[b]
        apart = kids[np.linalg.norm(heads[kids] - heads[b], axis=1) > tol]
        reaches = bool(len(apart)) and np.linalg.norm(heads[apart] - tails[b], axis=1).min() <= tol
        if len(apart):
            reached.append(reaches)
        if reaches:
            continue  # the tail already reaches a child (a rig built in Blender)
        if len(apart):
            incoming = _incoming_direction(heads, parents, b, tol, given)
            if incoming is None:
                choice = apart[np.argmax(subtree[apart])]
            else:
                out = heads[apart] - heads[b]
                out /= np.linalg.norm(out, axis=1, keepdims=True)
                choice = apart[np.argmax(out @ incoming)]
            new_tails[b] = heads[choice]
        elif len(kids):
            active[b] = False  # every child sits on this joint
        else:
            leaves.append(b)
    # Every tail that can reach a child does: the rig was built bone by bone (in Blender), and
    # its leaves' tails are drawn too, not guessed (a leg's last bone bent down from a thigh
    # raised at rest: the mesh past the knee along the thigh is not the shin's).
    authored = bool(reached) and all(reached)
    for b in leaves:
        if authored and np.linalg.norm(tails[b] - heads[b]) > tol:
            continue
        incoming = _incoming_direction(heads, parents, b, tol, given)
        if incoming is None:
            incoming = (tails[b] - heads[b]) / np.linalg.norm(tails[b] - heads[b])
        direction, length = _leaf_segment(b, heads, new_tails, incoming, active, leaves,
                                          points, parents)
        new_tails[b] = heads[b] + length * direction
    return Skeleton(heads, new_tails, parents), active


def _incoming_direction(heads, parents, b, tol, usable):
    """Unit direction from the nearest usable ancestor joint apart from b's head, or None."""
    p = parents[b]
    while p >= 0 and usable[p]:
        v = heads[b] - heads[p]
        n = np.linalg.norm(v)
        if n > tol:
            return v / n
        p = parents[p]
    return None


def _leaf_segment(b, heads, tails, incoming, active, leaves, points, parents):
    """Direction and length of a leaf (DESIGN.md §1.4): the mesh part beyond its parent (points
    past the plane through the leaf's head across the incoming direction) that is nearer to the
    leaf's head than to any other bone (other leaves: their heads). The leaf points at that
    part's mean and reaches its 95th percentile along it, so it stays inside the part (a toe turns
    forward, a fingertip follows its finger). Without such points: the incoming direction, half
    the parent's length."""
    p = parents[b]
    fallback = 0.5 * np.linalg.norm(tails[p] - heads[p]) if p >= 0 else 1.0
    if points is None or len(points) == 0:
        return incoming, fallback
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[:: max(1, len(pts) // LEAF_SAMPLE)]  # a mean and a percentile need no more
    rel = pts - heads[b]
    own = np.linalg.norm(rel, axis=1)
    part = rel @ incoming > 0
    leaf_set = set(leaves)
    for k in range(len(heads)):
        if k == b or k == p or not active[k]:
            continue
        other = np.linalg.norm(pts - heads[k], axis=1) if k in leaf_set else \
            segment_distance(pts, heads[k], tails[k])
        part &= own < other
    if not part.any():
        return incoming, fallback
    mean = rel[part].mean(axis=0)
    norm = np.linalg.norm(mean)
    direction = mean / norm if norm > 0 else incoming
    length = float(np.percentile(rel[part] @ direction, 95))
    return direction, max(length, 1e-3 * fallback)


def object_motion(mesh_world, target_rest_world, target_world):
    """A target object's motion since bind, as a map in the mesh's local space:
    W_mesh^-1 W_target W_target_rest^-1 W_mesh (a hook). Returns (3, 4)."""
    w = check_invertible(mesh_world, "the mesh object")
    rest = check_invertible(target_rest_world, "the pin object, as it was at bind",
                            "give it a non-zero scale on every axis and bind again")
    motion = np.asarray(target_world, float) @ np.linalg.inv(rest)
    return (np.linalg.solve(w, motion @ w))[:3, :]
