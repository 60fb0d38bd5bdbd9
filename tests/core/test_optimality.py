"""The solution is the minimiser of the energy (DESIGN.md §1.3), checked against an independent
dense least-squares solve that rebuilds every simplex from the formulas of §1.1."""

import numpy as np
import pytest

from simplex_deform.core import shapes
from simplex_deform.core.deformer import bind

from helpers import joint_rotation


def _with_fourth_vertex(tri):
    normal = np.cross(tri[1] - tri[0], tri[2] - tri[1])
    return np.vstack([tri, tri.mean(axis=0) + normal / np.sqrt(np.linalg.norm(normal))])


def _dense_problem(rest, tris, targets, beta_eff):
    """Residual r = J X - b over the unknowns X (vertices, then one explicit fourth vertex per
    triangle, DESIGN.md §1.1), one column per coordinate: sqrt(A) (M_i(X) - M_i(F)) and
    sqrt(beta A) (c_i(X) - c_i(F)). The targets F give the apex the target's own fourth vertex."""
    n, m = len(rest), len(tris)
    rows_j, rows_b = [], []
    for i, tri in enumerate(tris):
        u = rest[tri]
        area = 0.5 * np.linalg.norm(np.cross(u[1] - u[0], u[2] - u[1]))
        points = _with_fourth_vertex(u)
        u_inv = np.linalg.inv((points[:3] - points[3]).T)
        cols = [*tri, n + i]
        # M(P)[:, c] = sum_j (P_j - P_4) u_inv[j, c]: coefficients of the 4 points.
        coef = np.vstack([u_inv, -u_inv.sum(axis=0)])  # (4, 3)
        lin_rows = np.sqrt(area) * coef.T  # (3, 4): row c
        # beta term: the triangle centroid's displacement from the target's.
        beta_i = beta_eff[i] if np.ndim(beta_eff) else beta_eff  # one per face: bone follow
        trans_row = np.sqrt(beta_i * area) * np.array([1 / 3, 1 / 3, 1 / 3, 0.0])
        for local in [*lin_rows, trans_row]:
            row = np.zeros(n + m)
            row[cols] = local
            rows_j.append(row)
            rows_b.append(local @ _with_fourth_vertex(targets[i]))
    return np.array(rows_j), np.array(rows_b)


@pytest.mark.parametrize("mode", ["anchor", "beta", "pinned", "bone follow"])
def test_result_is_the_dense_least_squares_minimiser(mode, rng):
    rest, tris = shapes.tube(rings=6, sides=6)
    skeleton = shapes.chain_skeleton(2)
    owner = shapes.nearest_bone_owner(rest, tris, skeleton)
    options = {"anchor": {}, "beta": {"energy": "beta", "beta": 2.0},
               "pinned": {"pins": [3, 20], "energy": "beta", "beta": 0.5},
               "bone follow": {"bone_follow": 30.0}}[mode]
    deformer = bind(rest, tris, owner, skeleton, twist=True, joint_blend=0.3, **options)
    pose = joint_rotation(2, 1, (1, 0.3, 0), 80, (0, 0, 1))
    pose[1, :, :3] *= [1.1, 0.9, 1.05]
    pose[:, :, 3] += [0.2, 0.1, -0.3]
    x = deformer.deform(pose)
    beta_eff = options.get("beta", 0.0) / np.linalg.norm(np.ptp(rest, axis=0)) ** 2
    if mode == "bone follow":
        # The band depth's weight from its definition: 1 - max |2h - 1| over the corners'
        # chains' steps, squared (deformer.follow_weights), rebuilt here per corner.
        drivers = deformer.drivers
        w = drivers.point_weights.toarray()[:3 * len(tris)]
        depth = np.zeros(drivers.count)
        for k in range(drivers.count):
            steps = drivers.step_joint[k] >= 0
            if steps.any():
                depth[k] = max(1 - abs(2 * np.clip(h, 0, 1) - 1) for h in drivers.step_h[k][steps])
        weight = (1 - (w @ depth).reshape(-1, 3).max(axis=1)) ** 2
        assert 0 < weight.min() < 1 and weight.max() == 1.0  # bands and faces beyond them
        beta_eff = 30.0 / np.linalg.norm(np.ptp(rest, axis=0)) ** 2 * weight
    jac, b = _dense_problem(rest, tris, deformer.target_points(pose), beta_eff)
    n = len(rest)
    fixed = deformer.fixed
    free = np.setdiff1d(np.arange(jac.shape[1]), fixed)
    assert len(fixed) == (2 if mode == "pinned" else 0 if mode == "beta" else 1)
    dense = np.zeros((jac.shape[1], 3))
    dense[fixed] = x[fixed]
    dense[free] = np.linalg.lstsq(jac[:, free], b - jac[:, fixed] @ x[fixed], rcond=None)[0]
    assert np.abs(dense[:n] - x).max() <= 1e-8 * np.abs(x).max()

    def energy(positions):
        return float(((jac @ positions - b) ** 2).sum())

    def gradient(positions):
        return (2 * jac.T @ (jac @ positions - b))[free]

    # At the solver's vertices with the apexes at their optimum, the gradient vanishes.
    full = dense.copy()
    full[:n] = x
    at_rest = np.vstack([rest, dense[n:]])
    at_rest[fixed] = x[fixed]
    assert np.linalg.norm(gradient(full)) <= 1e-8 * np.linalg.norm(gradient(at_rest))
    e0 = energy(full)
    for _ in range(5):
        step = np.zeros_like(full)
        step[free] = rng.normal(size=(len(free), 3))
        assert energy(full + 1e-4 * step) > e0
