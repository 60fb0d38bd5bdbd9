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
K = G^T W G + beta H^T W H is the same for every coordinate and depends only on the rest mesh
(beta may differ per triangle: the bone follow term, deformer.follow_weights).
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


def build_simplices(vertices, triangles, dim, areas=None):
    """Simplices of a triangle mesh (DESIGN.md §1.1); triangles must be non-degenerate.
    areas: the triangles' areas (mesh.triangle_areas), if already known."""
    points = vertices[triangles]
    e1 = points[:, 0] - points[:, 2]
    e2 = points[:, 1] - points[:, 2]
    twice_area = np.linalg.norm(triangle_normals(vertices, triangles), axis=1) \
        if areas is None else 2.0 * areas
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


def _corner_blocks(s, beta):
    """Per triangle the (3, 3) block B_i[j, k] = A_i (sum_c G_i[c, j] G_i[c, k] + beta H_j H_k):
    G_i rows c < 2 hold R^-1[j, c] at corners j < 2 and -sum_j R^-1[j, c] at corner 2, H the
    centroid (1/3 per corner). beta: one weight, or one per triangle (the bone follow term,
    deformer.follow_weights). Symmetric exactly (each product is formed in one order)."""
    coef = np.concatenate([s.edge_inverse, -s.edge_inverse.sum(axis=1, keepdims=True)], axis=1)
    # gram[i, j, k] = sum_c coef[i, j, c] coef[i, k, c], c = 0 then 1 (as einsum sums, 2x
    # faster on contiguous columns).
    c0, c1 = np.ascontiguousarray(coef[:, :, 0]), np.ascontiguousarray(coef[:, :, 1])
    gram = c0[:, :, None] * c0[:, None, :]
    gram += c1[:, :, None] * c1[:, None, :]
    beta = np.asarray(beta, dtype=float)
    if beta.ndim:
        gram += beta[:, None, None] / CORNERS**2
    elif beta > 0:
        gram += beta / CORNERS**2
    return s.areas[:, None, None] * gram


@dataclass(frozen=True)
class ReducedSystem:
    """K on the mesh vertices, and the map from ideal corner positions to its right-hand side.

    rhs = to_rhs @ f, f[3*i + j] the ideal position of corner j of triangle i (d columns).
    """

    matrix: sp.csr_matrix  # (n, n)
    to_rhs: sp.csr_matrix  # (n, 3 m)
    beta: float = 0.0  # the translation term's largest weight (0: no translation term)


def assemble(simplices, n_vertices, beta):
    """Assemble K = G^T W G (+ beta H^T W H) and its right-hand-side map (DESIGN.md §1.3).

    Both are sums of one (3, 3) block per triangle (_corner_blocks): K scatters it onto the
    triangle's vertices, to_rhs onto (vertex, corner) pairs, so neither needs a sparse product
    (at 150k vertices 0.29 s -> 0.1 s against G^T W G built by products)."""
    s = simplices
    m = len(s.indices)
    block = _corner_blocks(s, beta)
    rows = np.broadcast_to(s.indices[:, :, None], block.shape).ravel()
    cols = np.broadcast_to(s.indices[:, None, :], block.shape).ravel()
    k = sp.csr_matrix((block.ravel(), (rows, cols)), shape=(n_vertices, n_vertices))
    # Column 3 i + k of to_rhs holds B_i[:, k] on the triangle's three vertices: CSC directly.
    to_rhs = sp.csc_matrix(
        (np.swapaxes(block, 1, 2).ravel(),
         np.broadcast_to(s.indices[:, None, :], block.shape).ravel(),
         np.arange(0, CORNERS * CORNERS * m + 1, CORNERS)),
        shape=(n_vertices, s.n_points),
    )
    largest = float(np.max(beta, initial=0.0))
    return ReducedSystem(((k + k.T) * 0.5).tocsr(), to_rhs.tocsr(), largest)
