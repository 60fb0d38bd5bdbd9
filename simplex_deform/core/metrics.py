"""Deformation quality measures (DESIGN.md §3), on rest and deformed positions of one mesh."""

import numpy as np

from .mesh import edge_face_pairs, triangle_normals


def volume(vertices, triangles):
    """Signed enclosed volume (divergence theorem); meaningful for closed meshes."""
    u = vertices[triangles]
    return float(np.einsum("ij,ij->i", u[:, 0], np.cross(u[:, 1], u[:, 2])).sum() / 6.0)


def volume_ratio(rest, deformed, triangles):
    return volume(deformed, triangles) / volume(rest, triangles)


def area_ratios(rest, deformed, triangles):
    a0 = np.linalg.norm(triangle_normals(rest, triangles), axis=1)
    a1 = np.linalg.norm(triangle_normals(deformed, triangles), axis=1)
    return a1 / a0


def distortion(rest, deformed, triangles):
    """Area-weighted mean of (s1-1)^2 + (s2-1)^2 over the per-triangle Jacobians."""
    e0 = frame_edges(rest, triangles)
    e1 = frame_edges(deformed, triangles)
    # Express the deformed edges in an orthonormal frame of the rest triangle: J = E1 E0^+.
    q, r = np.linalg.qr(e0)  # e0 (m, 3, 2): columns the two rest edges
    jac = e1 @ np.linalg.inv(r) @ np.swapaxes(q, 1, 2) @ q  # (m, 3, 2) in the rest frame
    s = np.linalg.svd(jac, compute_uv=False)
    per_face = ((s - 1.0) ** 2).sum(axis=1)
    area = np.linalg.norm(triangle_normals(rest, triangles), axis=1)
    return float((per_face * area).sum() / area.sum())


def frame_edges(v, triangles):
    """(m, 3, 2) each triangle's two edges from its first corner, as columns."""
    u = v[triangles]
    return np.stack([u[:, 1] - u[:, 0], u[:, 2] - u[:, 0]], axis=2)


def fold_overs(rest, deformed, triangles, threshold_degrees=90.0):
    """Number of interior edges whose dihedral angle changed by more than the threshold."""
    pairs = edge_face_pairs(triangles)

    def angles(v):
        n = triangle_normals(v, triangles)
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-300
        return np.arccos(np.clip((n[pairs[:, 0]] * n[pairs[:, 1]]).sum(axis=1), -1.0, 1.0))

    change = np.abs(angles(deformed) - angles(rest))
    return int(np.count_nonzero(change > np.radians(threshold_degrees)))
