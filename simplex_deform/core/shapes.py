"""Procedural meshes and skeletons for tests and benchmarks: a capped tube and a flat grid."""

import numpy as np

from .skeleton import Skeleton, segment_distance


def tube(rings=20, sides=16, radius=0.25, length=2.0, caps=True):
    """A closed tube along +Z from z=0 to z=length. Returns (vertices, triangles)."""
    angle = 2 * np.pi * np.arange(sides) / sides
    z = np.linspace(0.0, length, rings)
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(sides)], axis=1)
    vertices = (ring[None, :, :] + np.stack([0 * z, 0 * z, z], axis=1)[:, None, :]).reshape(-1, 3)
    r = np.arange(rings - 1)[:, None]
    s = np.arange(sides)[None, :]
    a = r * sides + s
    b = r * sides + (s + 1) % sides
    c = a + sides
    d = b + sides
    tris = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                           np.stack([a, d, c], -1).reshape(-1, 3)])
    if caps:
        n = len(vertices)
        vertices = np.concatenate([vertices, [[0.0, 0.0, 0.0], [0.0, 0.0, length]]])
        s = np.arange(sides)
        bottom = np.stack([np.full(sides, n), (s + 1) % sides, s], axis=1)
        top_ring = (rings - 1) * sides
        top = np.stack([np.full(sides, n + 1), top_ring + s, top_ring + (s + 1) % sides], axis=1)
        tris = np.concatenate([tris, bottom, top])
    return vertices, tris.astype(np.int64)


def tube_for_vertices(count, aspect=8.0, radius=0.25, length=2.0):
    """A capped tube with about `count` vertices and roughly square faces."""
    sides = max(8, int(round(np.sqrt(count * 2 * np.pi * radius / length))))
    rings = max(3, int(round(count / sides)))
    return tube(rings=rings, sides=sides, radius=radius, length=length)


def chain_skeleton(bones=2, length=2.0, axis=(0.0, 0.0, 1.0)):
    """`bones` connected bones of equal length along `axis` from the origin."""
    axis = np.asarray(axis, dtype=np.float64)
    joints = np.linspace(0.0, length, bones + 1)[:, None] * axis
    return Skeleton(joints[:-1], joints[1:], np.arange(bones) - 1)


def grid(nx=20, ny=10, width=2.0, height=1.0):
    """A flat grid in the XY plane (z = 0), x in [0, width]. Returns (vertices, triangles)."""
    x = np.linspace(0.0, width, nx)
    y = np.linspace(-height / 2, height / 2, ny)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    vertices = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    i = np.arange(nx - 1)[:, None]
    j = np.arange(ny - 1)[None, :]
    a = i * ny + j
    b = a + ny
    tris = np.concatenate([np.stack([a, b, b + 1], -1).reshape(-1, 3),
                           np.stack([a, b + 1, a + 1], -1).reshape(-1, 3)])
    return vertices, tris.astype(np.int64)


def grid_for_vertices(count, aspect=2.0):
    ny = max(2, int(round(np.sqrt(count / aspect))))
    nx = max(2, int(round(count / ny)))
    return grid(nx=nx, ny=ny, width=2.0, height=2.0 / aspect)


def nearest_bone_owner(vertices, triangles, skeleton):
    """Each triangle's owner: the bone whose segment is nearest its centroid (a simple baseline
    used by tests and benchmarks; the real segmentation is segmentation.py)."""
    c = vertices[triangles].mean(axis=1)
    dist = [segment_distance(c, h, t) for h, t in zip(skeleton.heads, skeleton.tails, strict=True)]
    return np.argmin(np.stack(dist, axis=1), axis=1)
