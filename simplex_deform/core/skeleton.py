"""Bones as rest segments, and their rest-to-pose transforms (DESIGN.md §1.2).

A bone transform is a (3, 4) affine map [M' | T'] from rest to posed space, in the mesh's local
coordinates: x_posed = M' @ x_rest + T'.
"""

from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError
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

    @property
    def count(self):
        return len(self.parents)

    @property
    def lengths(self):
        return np.linalg.norm(self.tails - self.heads, axis=1)

    @property
    def axes(self):
        """Unit rest directions head -> tail."""
        return (self.tails - self.heads) / self.lengths[:, None]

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


def matrix_transforms(skeleton, matrices):
    """Blender mode: the bone transforms are the given 4x4 rest-to-pose matrices D_b."""
    return as_transforms(matrices, skeleton.count)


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
    """Apply one (3, 4) affine map to points (n, 3)."""
    return points @ transform[:, :3].T + transform[:, 3]
