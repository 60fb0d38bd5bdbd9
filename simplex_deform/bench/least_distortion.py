"""`bench --least-distortion`: how low the distortion of the bench tube's bends can go (README,
Quality: the two rows the defaults lose). `metrics.distortion` is a sum over faces of
(s1-1)² + (s2-1)², the squared distance of each face's Jacobian from its nearest rotation, so
as-rigid-as-possible local-global iterations (Sorkine & Alexa 2007, per face) minimise it
exactly. Here the vertices the rig gives wholly to one bone are held on that bone; the rest is
free. Plain, the surface crumples; a rotation-smoothness term (Levi & Gotsman 2015) keeps it
smooth; the enclosed volume can be held at LBS's. Hundreds of nonlinear iterations per pose:
a measure of what the rows ask, not a deformer.
"""

import os

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from ..core import metrics
from ..core.mesh import edge_face_pairs, triangle_areas

ANGLES = (90.0, 135.0)
# (label, rotation smoothness, hold the volume at LBS's); smoothness in mean face areas.
RUNS = (("plain", 0.0, False), ("smooth 16, LBS's volume", 16.0, True),
        ("smooth 4, LBS's volume", 4.0, True))
ITERATIONS = 400


def jacobian_operator(rest, triangles):
    """Sparse (2m, n) G with G @ x the columns of each face's Jacobian (m, 2, 3) in an
    orthonormal frame of its rest triangle (as metrics.distortion), the faces' rest areas, and
    those frames (m, 3, 2)."""
    frame, upper = np.linalg.qr(metrics.frame_edges(rest, triangles))
    inverse = np.linalg.inv(upper)  # J = E1 @ inverse, E1 the deformed edges
    m = len(triangles)
    rows, cols, vals = [], [], []
    for c in range(2):
        row = 2 * np.arange(m) + c
        for corner, coefficient in ((0, -(inverse[:, 0, c] + inverse[:, 1, c])),
                                    (1, inverse[:, 0, c]), (2, inverse[:, 1, c])):
            rows.append(row)
            cols.append(triangles[:, corner])
            vals.append(coefficient)
    g = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(2 * m, len(rest)))
    return g, triangle_areas(rest, triangles), frame


def _volume_gradient(x, triangles):
    u = x[triangles]
    g = np.zeros_like(x)
    for k in range(3):
        np.add.at(g, triangles[:, k], np.cross(u[:, (k + 1) % 3], u[:, (k + 2) % 3]) / 6.0)
    return g


def least_distortion(rest, triangles, start, pinned, smoothness=0.0, volume=None,
                     iterations=ITERATIONS):
    """Positions minimising metrics.distortion from `start`, the `pinned` vertices held there.
    Each iteration: every face's nearest rotation (its 3D deformation gradient's, the normal
    carried along), smoothed toward its neighbours' by `smoothness` × the mean face area, then
    the positions that best fit them (one sparse solve). volume: the enclosed volume to hold
    (the constraint linearised at each step, one Lagrange multiplier)."""
    g, area, frame = jacobian_operator(rest, triangles)
    weights = sp.diags(np.repeat(area, 2))
    free = ~pinned
    normal = g.T @ weights @ g
    solve = spl.splu(normal[free][:, free].tocsc()).solve
    coupling = normal[free][:, pinned]
    pairs = edge_face_pairs(triangles)
    m = len(triangles)
    neighbours = sp.csr_matrix((np.ones(2 * len(pairs)), (np.r_[pairs[:, 0], pairs[:, 1]],
                                                          np.r_[pairs[:, 1], pairs[:, 0]])),
                               shape=(m, m))
    rest_normal = np.cross(frame[:, :, 0], frame[:, :, 1])
    x = np.array(start, dtype=np.float64)
    rotation = None
    for _ in range(iterations):
        jac = (g @ x).reshape(m, 2, 3).transpose(0, 2, 1)
        normal_now = np.cross(jac[:, :, 0], jac[:, :, 1])
        normal_now /= np.linalg.norm(normal_now, axis=1, keepdims=True) + 1e-300
        gradient = (np.einsum("mij,mkj->mik", jac, frame)
                    + normal_now[:, :, None] * rest_normal[:, None, :])
        pull = area[:, None, None] * gradient
        if rotation is not None and smoothness:
            pull = pull + smoothness * area.mean() * (neighbours @ rotation.reshape(m, 9)
                                                      ).reshape(m, 3, 3)
        u, _, vt = np.linalg.svd(pull)
        flip = np.ones((m, 3))
        flip[:, 2] = np.sign(np.linalg.det(u @ vt))
        rotation = (u * flip[:, None, :]) @ vt
        target = np.einsum("mik,mkj->mij", rotation, frame).transpose(0, 2, 1).reshape(-1, 3)
        rhs = g.T @ (weights @ target)
        step = x.copy()
        step[free] = solve(rhs[free] - coupling @ x[pinned])
        if volume is not None:
            grad = _volume_gradient(x, triangles)
            along = np.zeros_like(x)
            along[free] = solve(grad[free])
            missing = volume - metrics.volume(x, triangles) - (grad * (step - x)).sum()
            step += missing / (grad * along).sum() * along
        x = step
    return x


def cross_section(rest, x, bend_axis, height, thickness):
    """The tube's ring at rest height `height` (within `thickness`), posed: its extent along
    the bend axis and across it (within the ring's plane)."""
    ring = np.abs(rest[:, 2] - height) < thickness
    d = x[ring] - x[ring].mean(axis=0)
    along_axis = d @ bend_axis
    rest_of = d - np.outer(along_axis, bend_axis)
    direction = np.linalg.svd(rest_of, full_matrices=False)[2][0]
    return float(np.ptp(along_axis)), float(np.ptp(rest_of @ direction))


def main(out_dir="out", say=print):
    """Rows (also printed as a table) for the bench tube at each of ANGLES: LBS, the defaults
    and each of RUNS (started from the defaults, the rigid vertices put on their bones), and a
    picture of the 90° bend."""
    from . import quality_bench as qb

    obj, arm, bone, _, along = qb.two_bone_tube()
    case = qb.Case(obj, arm)
    axis = qb.bend_axis(along)
    rest_volume = metrics.volume(case.rest, case.tris)
    lines = ["| bend | method | volume | distortion | min area | fold-overs | self-int. | "
             "off bones % | joint ring: across / in the bend plane (rest 0.50 / 0.50) |",
             "|---|---|---|---|---|---|---|---|---|"]
    shown, rows = {}, []
    for degrees in ANGLES:
        qb.set_pose(arm, bone, "bend", degrees, along)
        case.use_blender(qb.LBS)
        lbs = case.positions(qb.LBS)
        defaults = case.positions(qb.DEFAULTS)
        rigid, placed = case.rigid_placement()
        # Crossing pairs of faces the rig puts wholly on one bone each, two different bones.
        on_one_bone = rigid[case.tris].all(axis=1)
        bone_of = np.argmax(case.weights, axis=1)[case.tris[:, 0]]
        a, b = qb._overlapping_pairs(lbs, case.tris).T
        on_bones = on_one_bone[a] & on_one_bone[b] & (bone_of[a] != bone_of[b])
        say(f"bend {degrees:g}°: {int(on_bones.sum())} crossing face pairs between faces "
            f"wholly on one bone each, placed by the rig")
        results = [(qb.LBS, lbs), (qb.DEFAULTS, defaults)]
        for label, smoothness, hold in RUNS:
            start = defaults.copy()
            start[rigid] = placed
            target = metrics.volume(lbs, case.tris) if hold else None
            x = least_distortion(case.rest, case.tris, start, rigid, smoothness, target)
            results.append((f"least distortion, {label}", x))
            say(f"  {label}: done")
        for name, x in results:
            r = qb.measure(case, x)
            ring = cross_section(case.rest, x, axis, 1.0, 0.026)
            rows.append({"pose": f"bend {degrees:g}°", "method": name, **r,
                         "ring_across": ring[0], "ring_in_plane": ring[1],
                         "rigid_crossing_pairs": int(on_bones.sum())})
            lines.append(f"| {degrees:g}° | {name} | {r['volume']:.3f} | {r['distortion']:.4f} "
                         f"| {r['min_area']:.3f} | {r['folds']} | {r['intersections']} | "
                         f"{r['follow']:.1f} | {ring[0]:.2f} / {ring[1]:.2f} |")
            if degrees == ANGLES[0]:
                shown[name] = x
    say("\n".join(lines))
    say(f"(rest volume {rest_volume:.4f}; {ITERATIONS} iterations each)")
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
        qb.set_pose(arm, bone, "bend", ANGLES[0], along)
        smooth = [shown[f"least distortion, {label}"] for label, mu, _ in RUNS if mu]
        qb.positions_picture(case, [qb.LBS, shown[qb.DEFAULTS]] + smooth,
                             os.path.join(out_dir, "least_distortion_tube.png"), tuple(axis))
    return rows
