"""The per-frame path (targets.driver_transforms: the chain trie over distinct step factors,
the bend stretch as vector terms) against a straightforward evaluation, driver by driver and
point by point, of the same maps (DESIGN.md §1.2, §1.3)."""

import numpy as np
import pytest

from simplex_deform.core import bands as bandlib
from simplex_deform.core import shapes
from simplex_deform.core import targets as tg
from simplex_deform.core.deformer import bind
from simplex_deform.core.rotations import polar, quat_from_matrix

from helpers import joint_rotation

DEFAULTS = dict(twist=True, joint_blend=2.5, band="limb", blend_map="face", bend_stretch=0.8)


def _slopes(dr, quantised):
    """{(joint, h, h_face, pivot): the mean h' of the band points whose driver takes that step},
    pair by pair (targets._power_slopes)."""
    sw, pw = dr.stretch_weights.tocsc(), dr.point_weights.tocsc()
    sums = {}
    for e, (k, j) in enumerate(zip(dr.stretch_source, dr.stretch_joint, strict=True)):
        col = sw[:, 4 * e].toarray().ravel()
        pts = np.nonzero(col)[0]
        if j not in dr.step_joint[k]:
            continue  # its step at h = 0, an identity, was dropped
        s = list(dr.step_joint[k]).index(j)
        h, hf = dr.step_h[k, s], dr.step_h_face[k, s]
        key = (j, hf, hf, 0.0, 0.0, 0.0) if quantised else (j, h, hf, *dr.pivot[k])
        total = sums.setdefault(key, [0.0, 0.0])
        total[0] += col[pts].sum()
        total[1] += pw[:, k].toarray().ravel()[pts].sum()
    return {key: a / b for key, (a, b) in sums.items()}


def _widening(sk, dr, j, slope, coef, settings):
    """(4, 4) the rest-space map x + q (I − d d^T)(x − J) of joint j (targets._widenings)."""
    d = bandlib.limb_direction(sk, dr.joint_parent[[j]], dr.joint_child[[j]])[0]
    q = max(1.0 + coef[j, 0] * slope, tg.SQUEEZE_FLOOR) ** (-0.5 * settings.bend_volume) - 1.0
    w = q * (np.eye(3) - np.outer(d, d))
    return tg._affine(np.eye(3) + w, -w @ sk.heads[dr.joint_child[j]])


def _driver_map(sk, bones, dr, k, g, quat, stretch, phi, settings, slopes=None, coef=None):
    """Driver k's (4, 4) map: its base, then each step G_j^h W_j Tw_c(τ φ) in turn (W_j the
    widening of the bend volume, where the step takes band points strictly inside)."""
    jc = dr.joint_child
    a = bones[dr.owner[k]].copy() if dr.owner[k] >= 0 else np.eye(4)
    if dr.base_joint[k] >= 0:
        j = dr.base_joint[k]
        a = a @ tg._twist_about(sk, jc[[j]], [dr.base_twist[k] * phi[j]])[0]
    quantised = settings.levels is not None and settings.blend_map != "bone"
    for s, j in enumerate(dr.step_joint[k]):
        if j < 0:
            break
        h, hf, tau = dr.step_h[k, s], dr.step_h_face[k, s], dr.step_twist[k, s]
        p = sk.heads[jc[j]]
        moved = g[j, :3, :3] @ p + g[j, :3, 3] - p
        lin = tg._fraction(quat[[j]], stretch[[j]], np.array([hf if quantised else h]))[0]
        if quantised:  # the joint's map raised to the face's fraction, about the joint
            placed = p + hf * moved - lin @ p
        else:  # about the driver's pivot q
            q = dr.pivot[k]
            lin_f = tg._fraction(quat[[j]], stretch[[j]], np.array([hf]))[0] \
                if settings.blend_map == "bone" else lin
            placed = lin_f @ (q - p) + p + hf * moved - lin @ q
        step = tg._affine(lin, placed)
        key = (j, hf, hf, 0.0, 0.0, 0.0) if quantised else (j, h, hf, *dr.pivot[k])
        if slopes is not None and 0 < hf < 1 and key in slopes:
            step = step @ _widening(sk, dr, j, slopes[key], coef, settings)
        if tau != 0:
            step = step @ tg._twist_about(sk, jc[[j]], [tau * phi[j]])[0]
        a = a @ step
    return a


def _reference_points(d, transforms):
    """Every simplex corner's target, summing its drivers' maps and its bend stretch terms one
    at a time: Σ_D w_D F_D(u) + Σ_(D,j) s (d_j·(u − J_j)) M_D d_j."""
    sk, dr, settings = d.skeleton, d.drivers, d.settings
    bones = tg._affine(transforms[:, :, :3], transforms[:, :, 3])
    jp, jc = dr.joint_parent, dr.joint_child
    phi = tg.joint_twists(sk, transforms, jp, jc)
    g = np.linalg.inv(bones[jp]) @ bones[jc] @ tg._twist_about(sk, jc, -phi)
    rot, stretch = polar(g[:, :3, :3])
    quat = quat_from_matrix(rot)
    slopes = coef = None
    if dr.stretch_terms:
        angle, axis, mu = tg._bend_parameters(quat)
        alpha = tg._stretch_share(settings.bend_stretch, angle, mu, dr.stretch_limits,
                                  dr.overlap_joints, dr.overlap_limits)[:, None]
        coef = np.concatenate([2 * alpha * mu[:, None], -alpha * angle[:, None] * axis], 1)
        if settings.bend_volume > 0:
            slopes = _slopes(dr, settings.levels is not None and settings.blend_map != "bone")
    maps = np.array([_driver_map(sk, bones, dr, k, g, quat, stretch, phi, settings, slopes,
                                 coef) for k in range(dr.count)])
    u = d.rest[d.triangles].reshape(-1, 3)
    n = len(u)
    w = dr.point_weights[:n].tocoo()
    out = np.zeros((n, 3))
    np.add.at(out, w.row, w.data[:, None] * (np.einsum("kij,kj->ki", maps[w.col, :3, :3],
                                                       u[w.row]) + maps[w.col, :3, 3]))
    if dr.stretch_terms:
        s = dr.stretch_weights[:n].tocoo()
        e, kk = s.col // 4, s.col % 4
        j = dr.stretch_joint[e]
        dj = bandlib.limb_direction(sk, jp[j], jc[j])
        along = (dj * (u[s.row] - sk.heads[jc[j]])).sum(axis=1)
        md = np.einsum("kij,kj->ki", maps[dr.stretch_source[e], :3, :3], dj)
        np.add.at(out, s.row, (s.data * coef[j, kk] * along)[:, None] * md)
    return out.reshape(-1, 3, 3)


CASES = {
    "defaults": DEFAULTS,
    "exact levels": {**DEFAULTS, "levels": None},
    "bone map": {**DEFAULTS, "blend_map": "bone"},
    "bend volume": {**DEFAULTS, "bend_volume": 1.0},
    "bend volume, exact levels": {**DEFAULTS, "bend_volume": 1.0, "levels": None},
    "bone band": dict(twist=True, joint_blend=0.3, band="bone", blend_map="joint"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_frame_maps_equal_a_driver_by_driver_evaluation(case):
    v, t = shapes.tube(rings=31, sides=12)
    sk = shapes.chain_skeleton(3)
    owner = shapes.nearest_bone_owner(v, t, sk)
    d = bind(v, t, owner, sk, path="solve", **CASES[case])
    # Every driver is a distinct chain (equal ones are merged at bind).
    assert len(np.unique(d.drivers.plan.chain_node)) == d.drivers.count
    assert (d.drivers.stretch_terms > 0) == (CASES[case]["band"] == "limb")
    # Bone 1 bent at its head, bone 2 bent and twisted at its own on top of that.
    first = joint_rotation(3, 1, (1, 0, 1), 80.0, (0, 0, 2 / 3))
    second = joint_rotation(3, 2, (0, 1, 1), 110.0, (0, 0, 4 / 3))
    pose = (tg._affine(first[:, :, :3], first[:, :, 3])
            @ tg._affine(second[:, :, :3], second[:, :, 3]))[:, :3]
    ref = _reference_points(d, pose)
    assert np.abs(d.target_points(pose) - ref).max() < 1e-12 * np.ptp(v)
    # The solve path (the bend stretch through StretchMap) and the Φ path (θ's linear map,
    # as target_points) give the same positions.
    phi = bind(v, t, owner, sk, path="phi", **CASES[case])
    assert np.abs(phi.deform(pose) - d.deform(pose)).max() < 1e-10 * np.ptp(v)
