"""Joint Follow (core/joint_follow.py, README "Joint Follow"): each joint's cross-section pulled
toward where the rig's bent limb passes, each anchored piece placed by its joints."""

import numpy as np
import pytest

from simplex_deform.core import metrics, shapes
from simplex_deform.core.deformer import bind
from simplex_deform.core.errors import InvalidInputError
from simplex_deform.core.joint_follow import DEFAULT_JOINT_FOLLOW, beam_offsets
from simplex_deform.core.system import assemble, build_simplices
from simplex_deform.core.targets import (
    DEFAULT_BEND_STRETCH,
    DEFAULT_BEND_VOLUME,
    DEFAULT_JOINT_BLEND,
)

from helpers import creature_owner, joint_rotation, rigid_placement

BANDS = dict(twist=True, joint_blend=DEFAULT_JOINT_BLEND, band="limb", blend_map="face",
             bend_stretch=DEFAULT_BEND_STRETCH, bend_volume=DEFAULT_BEND_VOLUME)
X = (1.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def tube():
    v, t = shapes.tube(rings=40, sides=16, radius=0.25, length=3.0)
    sk = shapes.chain_skeleton(3, 3.0)
    return v, t, sk, shapes.nearest_bone_owner(v, t, sk)


def test_the_correction_is_the_energy_s_minimiser(tube):
    """The low-rank correction (Woodbury, with each anchored piece's translation fitted to its
    slabs) equals minimising the energy with the slabs' terms and no anchor, solved whole."""
    v, t, sk, owner = tube
    d = bind(v, t, owner, sk, **BANDS, joint_follow=0.7)
    follow = d.joint_follow
    assert follow is not None and (follow.slabs.joint >= 0).sum() == 2
    transforms = joint_rotation(3, 1, X, 70.0, sk.heads[1])
    transforms[2] = joint_rotation(3, 2, (0.0, 1.0, 0.0), 50.0, sk.heads[2])[2] @ \
        np.vstack([transforms[1], [0, 0, 0, 1]])
    x = d.deform(transforms)
    frame = d._frame(transforms)
    p = follow.targets(frame[3], frame[2][:, 0])
    c = follow.slabs.weights
    # Each slab's weight: the follow over its compliance c K_ff^-1 c^T.
    c_free = c[:, d.free].toarray()
    s = np.einsum("kf,fk->k", c_free, d.split.solve_free(c_free.T))
    w = 0.7 / s
    system = assemble(build_simplices(v, t, 3), len(v), 0.0)
    b = system.to_rhs @ d.target_points(transforms).reshape(-1, 3)
    whole = (system.matrix + c.T @ (c.multiply(w[:, None]))).toarray()
    expected = np.linalg.solve(whole, b + c.T @ (w[:, None] * p))
    assert np.abs(x - expected).max() < 1e-9 * np.ptp(v)


def test_the_beam_offset_is_the_corner_without_a_bend_and_inside_it_with_one():
    xy = beam_offsets(np.radians([0.0, 90.0]), np.zeros(2))
    assert np.allclose(xy[0], 0.0)
    # A band turning 90° by the two-sided smoothstep, from the parent's edge to the joint's
    # plane: across toward the child, and short of the corner along the parent.
    assert 0.3 < xy[1, 0] < 0.45 and -0.2 < xy[1, 1] < 0.0


def test_the_stocky_biped_sits_on_its_bones():
    """Hips and knees 90°: two joints' bands share its whole thigh, and the bands alone lie
    9.6% of its size off its bones, its legs one S (README, A second held-out study). Held at
    its joints, the legs bend at the hip and the knee: under half of that, and no fold."""
    c = shapes.biped()
    owner = creature_owner(c)
    transforms = shapes.pose_transforms(c.skeleton, c.names, c.poses["sit: hips 90°, knees 90°"])
    rigid, placed = rigid_placement(c, transforms)
    size = np.linalg.norm(np.ptp(c.vertices, axis=0))
    off = {}
    for follow in (0.0, DEFAULT_JOINT_FOLLOW):
        x = bind(c.vertices, c.triangles, owner, c.skeleton, **BANDS,
                 joint_follow=follow).deform(transforms)
        off[follow] = np.linalg.norm(x[rigid] - placed, axis=1).mean() / size
        assert metrics.fold_overs(c.vertices, x, c.triangles) == 0
    assert off[0.0] > 0.08, off
    assert off[DEFAULT_JOINT_FOLLOW] < 0.5 * off[0.0], off


def test_a_pinned_or_rigid_piece_is_left_as_the_bands_put_it(tube):
    """A pin places its piece as the user asks, and a rigid piece spans no joint: neither is
    pulled at its joints."""
    v, t, sk, owner = tube
    transforms = joint_rotation(3, 1, X, 90.0, sk.heads[1])
    pins = np.nonzero(v[:, 2] > 2.9)[0]
    plain = bind(v, t, owner, sk, **BANDS, pins=pins).deform(transforms)
    held = bind(v, t, owner, sk, **BANDS, pins=pins, joint_follow=1.0)
    assert held.joint_follow is None
    assert np.abs(held.deform(transforms) - plain).max() == 0.0
    rigid = bind(v, t, np.zeros_like(owner), sk, **BANDS, joint_follow=1.0)
    assert rigid.joint_follow is None


def test_off_with_bone_follow_and_with_the_bone_band(tube):
    v, t, sk, owner = tube
    assert bind(v, t, owner, sk, **BANDS, bone_follow=10.0, joint_follow=1.0).joint_follow \
        is None
    assert bind(v, t, owner, sk, twist=True, joint_blend=0.5, band="bone", blend_map="joint",
                joint_follow=1.0).joint_follow is None


def test_bind_anchors_a_piece_where_it_is_told(tube):
    """core.proxy anchors its decimated copy at the mesh's own anchors (bind's anchors=), not
    with pins: a pinned piece takes no Joint Follow, an anchored one has its translation
    fitted."""
    v, t, sk, owner = tube
    own = bind(v, t, owner, sk, **BANDS).report.anchors
    told = int(t[owner == 0][3, 0])
    assert told not in own
    d = bind(v, t, owner, sk, **BANDS, anchors=[told], joint_follow=0.3)
    assert d.report.anchors == [told] and d.joint_follow is not None
    with pytest.raises(InvalidInputError):
        bind(v, t, owner, sk, **BANDS, anchors=[len(v)])
