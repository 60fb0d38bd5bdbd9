"""Test helpers: poses and rigid motions."""

import numpy as np

from simplex_deform.core.rotations import axis_angle_matrix
from simplex_deform.core.skeleton import identity_transforms


def rotation(axis, degrees):
    return axis_angle_matrix(np.asarray([axis], float), np.radians([degrees]))[0]


def joint_rotation(count, bone, axis, degrees, pivot):
    """Transforms rotating `bone` and every later bone of a chain about `pivot`."""
    transforms = identity_transforms(count)
    r = rotation(axis, degrees)
    pivot = np.asarray(pivot, float)
    for b in range(bone, count):
        transforms[b, :, :3] = r
        transforms[b, :, 3] = pivot - r @ pivot
    return transforms


def random_rigid(rng, scale=1.0):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return np.concatenate([q, scale * rng.normal(size=(3, 1))], axis=1)
