"""Twist spreading and joint blending (DESIGN.md §1.2) on a two-bone tube."""

import numpy as np
import pytest

from simplex_deform.core import metrics
from simplex_deform.core.deformer import bind
from simplex_deform.core.skeleton import segment_transforms
from simplex_deform.core.targets import DEFAULT_JOINT_BLEND

from helpers import joint_rotation

RINGS, SIDES, RADIUS = 41, 24, 0.25


def _rings(x):
    return x[: RINGS * SIDES].reshape(RINGS, SIDES, 3)


def _ring_radii(x):
    r = _rings(x)
    return np.linalg.norm(r - r.mean(axis=1, keepdims=True), axis=2).mean(axis=1) / RADIUS


def _ring_angles(x):
    """Angle (degrees) of each ring's first vertex about the ring centre, rest angle 0."""
    r = _rings(x)
    c = r.mean(axis=1)
    return np.degrees(np.arctan2(r[:, 0, 1] - c[:, 1], r[:, 0, 0] - c[:, 0]))


def _twist_pose(skeleton, mode, degrees):
    if mode == "matrix":
        return joint_rotation(2, 1, (0, 0, 1), degrees, (0, 0, 1))
    return segment_transforms(skeleton, skeleton.heads, skeleton.tails,
                              rolls=[0.0, np.radians(degrees)])


@pytest.mark.parametrize("mode", ["matrix", "segment"])
def test_twist_spreads_progressively_along_the_bone(two_bone_tube, mode):
    v, t, sk, owner = two_bone_tube
    deformer = bind(v, t, owner, sk, twist=True)
    x = deformer.deform(_twist_pose(sk, mode, 90.0))
    z = _rings(v)[:, 0, 2]
    along = (z >= 1.0) & (z <= 2.0)
    expected = 90.0 * (z[along] - 1.0)
    assert np.abs(_ring_angles(x)[along] - expected).max() < 4.0
    assert np.abs(_ring_angles(x)[z <= 0.5]).max() < 1.0  # the parent stays put


@pytest.mark.parametrize("mode", ["matrix", "segment"])
def test_a_179_degree_twist_keeps_the_cross_section(two_bone_tube, mode):
    v, t, sk, owner = two_bone_tube
    pose = _twist_pose(sk, mode, 179.0)
    x = bind(v, t, owner, sk, twist=True).deform(pose)
    assert _ring_radii(x).min() >= 0.9
    assert metrics.area_ratios(v, x, t).min() >= 0.3
    # Without twist spreading the joint collapses (the candy wrapper).
    hard = bind(v, t, owner, sk, twist=False).deform(pose)
    assert _ring_radii(hard)[RINGS // 2] < 0.5


@pytest.mark.parametrize("energy", ["anchor", "beta"])
def test_joint_blending_keeps_a_bend_from_folding(two_bone_tube, energy):
    v, t, sk, owner = two_bone_tube
    pose = joint_rotation(2, 1, (1, 0, 0), 90.0, (0, 0, 1))
    blended = bind(v, t, owner, sk, energy=energy, joint_blend=DEFAULT_JOINT_BLEND, band="limb",
                   blend_map="face").deform(pose)
    assert metrics.fold_overs(v, blended, t) == 0
    assert metrics.area_ratios(v, blended, t).min() >= 0.5
    hard = bind(v, t, owner, sk, energy=energy, joint_blend=0.0).deform(pose)
    assert metrics.fold_overs(v, hard, t) > 0
    assert metrics.volume_ratio(v, hard, t) < 0.9
    # The band keeps more volume than hard boundaries (it still loses some: README, Quality).
    assert metrics.volume_ratio(v, blended, t) > metrics.volume_ratio(v, hard, t) + 0.03


BANDS = {"bone": dict(band="bone", blend_map="joint", joint_blend=0.5),
         "limb": dict(band="limb", blend_map="face", joint_blend=2.0)}


@pytest.mark.parametrize("band", list(BANDS))
@pytest.mark.parametrize("energy", ["anchor", "beta"])
def test_blending_and_twist_keep_volume_through_a_179_degree_twist(two_bone_tube, energy, band):
    v, t, sk, owner = two_bone_tube
    pose = joint_rotation(2, 1, (0, 0, 1), 179.0, (0, 0, 1))
    x = bind(v, t, owner, sk, energy=energy, twist=True, **BANDS[band]).deform(pose)
    assert metrics.volume_ratio(v, x, t) >= 0.99
    assert metrics.fold_overs(v, x, t) == 0


@pytest.mark.parametrize("band", list(BANDS))
def test_quantised_levels_approach_the_exact_maps(two_bone_tube, band, monkeypatch):
    """The twist's samples (levels) and the band fractions' rounding (targets.H_LEVELS) both
    approach the exact per-point maps; at the defaults within 1% of the tube's length."""
    from simplex_deform.core import targets

    v, t, sk, owner = two_bone_tube
    pose = joint_rotation(2, 1, (1, 0, 1), 120.0, (0, 0, 1))
    settings = dict(twist=True, **BANDS[band])
    exact = bind(v, t, owner, sk, levels=None, path="solve", **settings).deform(pose)

    def error(levels):
        return np.abs(bind(v, t, owner, sk, levels=levels, **settings).deform(pose) - exact).max()

    assert error(16) < 0.01 * 2.0  # 1% of the tube's length at the defaults
    monkeypatch.setitem(targets.H_LEVELS, band, 1024)  # h's rounding out of the way
    errors = [error(k) for k in (4, 16, 64)]
    assert errors[0] > errors[1] > errors[2]
    rounded = []
    for h_levels in (4, 16, 64):
        monkeypatch.setitem(targets.H_LEVELS, band, h_levels)
        rounded.append(error(64))
    assert rounded[0] > rounded[1] > rounded[2]
