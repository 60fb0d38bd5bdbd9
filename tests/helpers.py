"""Test helpers: poses, rigid motions and procedural creatures' rigs."""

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


def creature_owner(creature):
    """Each triangle's owner from the creature's weights: the bone weighing most on its corners."""
    return np.argmax(creature.weights[creature.triangles].sum(axis=1), axis=1)


def rigid_placement(creature, transforms):
    """The vertices the creature's rig gives wholly to one bone (weight > 0.99), and where that
    bone's map (transforms (B, 3, 4)) puts them."""
    rigid = creature.weights.max(axis=1) > 0.99
    bone = np.argmax(creature.weights[rigid], axis=1)
    placed = np.einsum("kij,kj->ki", transforms[bone, :, :3], creature.vertices[rigid]) + \
        transforms[bone, :, 3]
    return rigid, placed


def random_rigid(rng, scale=1.0):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return np.concatenate([q, scale * rng.normal(size=(3, 1))], axis=1)


def brute_force_crossings(vertices, triangles):
    """An independent crossing counter for small meshes (Möller–Trumbore, every segment against
    every triangle): how many times each segment origin -> end crosses the surface."""
    p0, p1, p2 = (vertices[triangles[:, k]] for k in range(3))
    e1, e2 = p1 - p0, p2 - p0
    size = float(np.linalg.norm(np.ptp(vertices, axis=0)))

    def crossings(origins, ends):
        counts = np.zeros(len(origins), dtype=np.int64)
        for i, (o, e) in enumerate(zip(origins, ends, strict=True)):
            d = e - o
            length = np.linalg.norm(d)
            if length < 1e-12:
                continue
            h = np.cross(d, e2)
            a = (e1 * h).sum(axis=1)
            ok = np.abs(a) > 1e-14
            f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
            s = o - p0
            u = f * (s * h).sum(axis=1)
            q = np.cross(s, e1)
            v = f * (q @ d)
            t = f * (e2 * q).sum(axis=1)
            eps = 1e-4 * size / length
            hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > eps) & (t < 1 - eps)
            counts[i] = int(hit.sum())
        return counts

    return crossings


def merge_meshes(*parts):
    """Concatenate (vertices, triangles) pairs into one mesh."""
    vertices, triangles, offset = [], [], 0
    for v, t in parts:
        vertices.append(v)
        triangles.append(t + offset)
        offset += len(v)
    return np.concatenate(vertices), np.concatenate(triangles)


def as_polygons(triangles):
    return triangles.ravel(), 3 * np.arange(len(triangles)), np.full(len(triangles), 3)
