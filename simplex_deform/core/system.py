"""The sparse least-squares system of the simplex energy (DESIGN.md §1.1, §1.3).

A face's target is given as the *ideal positions* f_i of its corners (its owner's map applied to
the rest triangle). With M_i the simplex transformation and c_i the triangle centroid,

    E = sum_i A_i (||M_i(x) - M_i(f_i)||_F^2 + beta ||c_i(x) - c_i(f_i)||^2).

For a bone's affine map (M', T') the first term is the paper's ||M_i - M'||^2; for a map that
varies along the bone (twist spreading, joint blending) the target is that map's discrete
Jacobian over the face, so neighbouring faces of one bone ask for compatible shapes.

The 3D fourth vertex (DESIGN.md §1.1) couples only to its own triangle and is free, so its
Schur elimination is done in closed form: the optimal apex matches the target's normal column
exactly, which leaves the in-plane part ||(V_e - F_e) R_i^-1||^2 with E_i = Q_i R_i the QR of
the rest edge matrix [u1-u3, u2-u3] (tests/core/test_optimality.py solves the energy with explicit
apex unknowns and gets the same answer). The 2D mode is the same operator on x and y only.
K = G^T W G + beta H^T W H is the same for every coordinate and depends only on the rest mesh.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .mesh import triangle_normals

CORNERS = 3


@dataclass(frozen=True)
class Simplices:
    """Rest triangles with their in-plane inverse edge matrices."""

    dim: int  # coordinates solved: 3, or 2 for a planar mesh (z kept)
    indices: np.ndarray  # (m, 3) vertex indices
    points: np.ndarray  # (m, 3, 3) rest corner positions
    edge_inverse: np.ndarray  # (m, 2, 2) R_i^-1
    areas: np.ndarray  # (m,) rest triangle areas (the weights A_i)

    @property
    def n_points(self):
        return self.points.shape[0] * CORNERS


def build_simplices(vertices, triangles, dim):
    """Simplices of a triangle mesh (DESIGN.md §1.1); triangles must be non-degenerate."""
    points = vertices[triangles]
    e1 = points[:, 0] - points[:, 2]
    e2 = points[:, 1] - points[:, 2]
    twice_area = np.linalg.norm(triangle_normals(vertices, triangles), axis=1)
    # R = [[a, b], [0, c]]: the edges [e1, e2] in an orthonormal frame of the triangle's plane
    # (for a planar mesh that is U = [u1-u3, u2-u3] up to a rotation, which E ignores).
    a = np.linalg.norm(e1, axis=1)
    b = (e1 * e2).sum(axis=1) / a
    c = twice_area / a
    inverse = np.zeros((len(triangles), 2, 2))
    inverse[:, 0, 0] = 1.0 / a
    inverse[:, 0, 1] = -b / (a * c)
    inverse[:, 1, 1] = 1.0 / c
    return Simplices(dim, triangles, points, inverse, 0.5 * twice_area)


def _operator_parts(s):
    """G and H as COO parts (rows, corner j, coefficient), shared by the global operator
    (columns = vertices) and the local one (columns = corners).

    G row 2i + c: R^-1[j, c] at corner j < 2 and -sum_j R^-1[j, c] at corner 2.
    H row i: the centroid, 1/3 at each corner.
    """
    m = len(s.indices)
    coef = np.concatenate([s.edge_inverse, -s.edge_inverse.sum(axis=1, keepdims=True)], axis=1)
    g_rows = np.broadcast_to((2 * np.arange(m))[:, None, None] + np.arange(2), coef.shape)
    corners = np.broadcast_to(np.arange(CORNERS)[None, :, None], coef.shape)
    h_rows = np.repeat(np.arange(m), CORNERS)
    h_corners = np.tile(np.arange(CORNERS), m)
    h_vals = np.full(len(h_rows), 1.0 / CORNERS)
    return (g_rows.ravel(), corners.ravel(), coef.ravel()), (h_rows, h_corners, h_vals)


@dataclass(frozen=True)
class ReducedSystem:
    """K on the mesh vertices, and the map from ideal corner positions to its right-hand side.

    rhs = to_rhs @ f, f[3*i + j] the ideal position of corner j of triangle i (d columns).
    """

    matrix: sp.csr_matrix  # (n, n)
    to_rhs: sp.csr_matrix  # (n, 3 m)


def assemble(simplices, n_vertices, beta):
    """Assemble K = G^T W G (+ beta H^T W H) and its right-hand-side map (DESIGN.md §1.3)."""
    s = simplices
    m = len(s.indices)
    operators = []
    for (rows, corners, vals), n_rows, weight in zip(
        _operator_parts(s), (2 * m, m), (s.areas, beta * s.areas), strict=True
    ):
        if n_rows == m and beta <= 0:
            continue
        tri = rows // (n_rows // m)
        glob = sp.csr_matrix((vals, (rows, s.indices[tri, corners])), shape=(n_rows, n_vertices))
        local = sp.csr_matrix((vals, (rows, CORNERS * tri + corners)), shape=(n_rows, s.n_points))
        weighted = (glob.T.multiply(np.repeat(weight, n_rows // m)[None, :])).tocsr()
        operators.append((weighted @ glob, weighted @ local))
    k = sum(op[0] for op in operators).tocsr()
    to_rhs = sum(op[1] for op in operators).tocsr()
    return ReducedSystem(((k + k.T) * 0.5).tocsr(), to_rhs)
