"""Segmentation without weights (DESIGN.md §1.4-1.5, issue 12): bones outside the mesh, bounded
open ends, the reach limit, loose pieces owned whole, leaf segments; with the independent
brute-force crossing counter."""

import numpy as np

from simplex_deform.bench import segmentation_bench as bench
from simplex_deform.core import segmentation as seg
from simplex_deform.core import shapes
from simplex_deform.core.skeleton import Skeleton, skeleton_from_joints

from helpers import as_polygons, brute_force_crossings


def _segment(v, t, sk, **kw):
    return seg.segment(v, as_polygons(t), sk, crossings=brute_force_crossings(v, t), **kw)


def test_every_finger_piece_goes_whole_to_its_own_bone():
    v, t, sk, reference = bench.procedural_hand()
    owner, report = _segment(v, t, sk)
    pieces, count = seg.face_pieces(v, t, np.arange(len(t)), len(t))
    assert count == report.pieces == 16 and report.whole_pieces == 16
    split = [p for p in range(count) if not (owner[pieces == p] == reference[pieces == p]).all()]
    assert split == []
    # Per face (no piece rule, no island merging) the pieces overlapping the next knuckle are
    # cut at it: the rule is what keeps them whole.
    per_face, _ = _segment(v, t, sk, whole_pieces=False, merge=False)
    cut = [p for p in range(count) if len(np.unique(per_face[pieces == p])) > 1]
    assert len(cut) >= 5


def test_a_loose_piece_with_locked_faces_follows_them():
    v, t, sk, reference = bench.procedural_hand()
    pieces, _ = seg.face_pieces(v, t, np.arange(len(t)), len(t))
    piece = pieces[np.nonzero(reference == 4)[0][0]]  # a finger's first segment
    faces = np.nonzero(pieces == piece)[0]
    locked = np.zeros(len(t), bool)
    locked[faces[: len(faces) // 2 + 1]] = True  # most of it, by hand, to the next finger
    locked_owner = np.full(len(t), 7)
    owner, _ = _segment(v, t, sk, locked=locked, locked_owner=locked_owner)
    assert (owner[faces] == 7).all()
    others = pieces != piece
    assert (owner[others] == reference[others]).all()


def test_a_leaf_end_pointing_across_the_body_captures_nothing():
    v, t, sk, reference, foot = bench.procedural_animal()
    owner, report = _segment(v, t, sk)
    far = reference <= 3  # body, head, ear
    assert not (owner[far] == foot).any()
    assert (owner[reference == foot] == foot).mean() > 0.9  # the paw stays the foot's
    _, areas = seg.face_centroids_and_areas(v, t, np.arange(len(t)), len(t))
    assert bench.scores(owner, reference, areas, sk.parents)[1] == 0.0


def test_an_open_end_reaches_one_bone_length():
    v, t = shapes.tube(rings=41, sides=12, length=4.0)
    sk = Skeleton([[0, 0, 0.0]], [[0, 0, 1.0]], [-1])
    c = v[t].mean(axis=1)
    dist, _, _ = seg._block_distances(c, sk.heads, sk.tails, np.array([True]),
                                      np.array([True]), np.array([True]))
    z = c[:, 2]
    assert np.isfinite(dist[(z > 0.1) & (z < 1.9), 0]).all()
    assert np.isinf(dist[z > 2.1, 0]).all()


def test_a_bone_outside_the_mesh_owns_nothing():
    v, t = shapes.tube(rings=21, sides=16, radius=0.25)
    # The tube's bone, and one beside it in the air, 0.15 from the surface: nearer to the
    # faces on that side than the tube's own bone.
    sk = Skeleton([[0, 0, 0.1], [0.4, 0, 0.1]], [[0, 0, 1.9], [0.4, 0, 1.9]], [-1, -1])
    owner, report = _segment(v, t, sk)
    assert report.outside_bones == 1 and (owner == 0).all()
    kept, _ = _segment(v, t, sk, inside_only=False)
    assert (kept == 1).sum() > 0.1 * len(t)


def test_a_bone_partly_outside_counts_by_its_inside_part():
    v, t = shapes.tube(rings=21, sides=16, radius=0.25)
    # A chain along the tube whose second bone leaves it through the cap (z = 2) and runs
    # on to z = 2.8: only its part inside (to z = 2) counts.
    sk = Skeleton([[0, 0, 0.1], [0, 0, 1.0]], [[0, 0, 1.0], [0, 0, 2.8]], [-1, 0])
    inside, _, lo, hi = seg.bone_inside(sk, brute_force_crossings(v, t), v, np.ones(2, bool))
    assert lo[0] == 0 and hi[0] == 1
    assert abs(1.0 + hi[1] * 1.8 - 2.0) < 0.06  # the cap, found by bisection
    owner, report = _segment(v, t, sk)
    assert report.clipped_bones == 1 and report.outside_bones == 0
    z = v[t].mean(axis=1)[:, 2]
    assert (owner[z > 1.05] == 1).all() and (owner[z < 0.95] == 0).all()


def test_a_leaf_turns_to_the_mesh_part_beyond_its_parent():
    # A leg going down to an ankle, a foot going forward (+y) along the ground: a toe leaf
    # whose importer's tail points anywhere follows the foot and stays inside it.
    ankle = np.array([0.0, 0.0, 0.2])
    heads = np.array([[0.0, 0.0, 1.0], ankle])
    tails = heads + [0.1, 0.0, 0.0]
    foot = np.array([[x, y, z] for x in (-0.05, 0.05) for y in np.linspace(0.0, 0.6, 13)
                     for z in (0.0, 0.15)])
    leg = np.array([[x, 0.0, z] for x in (-0.08, 0.08) for z in np.linspace(0.25, 1.0, 8)])
    sk, active = skeleton_from_joints(heads, tails, [-1, 0], points=np.vstack([foot, leg]))
    assert active.all()
    assert sk.axes[1] @ [0.0, 1.0, 0.0] > 0.9
    assert 0.3 < sk.lengths[1] <= 0.6 + 1e-9


def test_a_rig_drawn_bone_by_bone_keeps_its_leaves():
    # An insect's leg: a femur raised up and out to the knee, a tibia (the leaf) drawn down to
    # the foot. Every tail that can reach a child does, so the tails were drawn, not guessed:
    # the leaf keeps its own (re-derived, it turned up along the femur: the mesh past the knee
    # along the femur's direction is not the tibia's). A guessed rig still re-derives it.
    knee, foot = np.array([0.4, 0.0, 0.7]), np.array([0.6, 0.0, 0.1])
    heads = np.array([[0.0, 0.0, 0.5], [0.2, 0.0, 0.5], knee])
    tails = np.array([[0.2, 0.0, 0.5], knee, foot])
    tibia = knee + np.linspace(0.05, 1.0, 12)[:, None] * (foot - knee)
    femur = heads[1] + np.linspace(0.0, 1.0, 8)[:, None] * (knee - heads[1])
    points = np.vstack([tibia, femur, femur + [0, 0, 0.05]])
    sk, _ = skeleton_from_joints(heads, tails, [-1, 0, 1], points=points)
    np.testing.assert_allclose(sk.tails[2], foot)
    guessed = tails.copy()
    guessed[1] = knee + [0.0, 0.1, 0.0]  # an importer's tail: off the child's head
    sk, _ = skeleton_from_joints(heads, guessed, [-1, 0, 1], points=points)
    assert not np.allclose(sk.tails[2], foot)


def test_loose_vertices_are_no_pieces_and_the_fallback_is_checked():
    v, t = shapes.tube(rings=9, sides=8)
    v = np.vstack([v, [[5.0, 5.0, 5.0]]])  # a vertex no face uses
    owner, report = _segment(v, t, shapes.chain_skeleton(2))
    assert report.pieces == 1 and report.whole_pieces == 0
    with np.testing.assert_raises(seg.InvalidInputError):
        _segment(v, t, shapes.chain_skeleton(2), fallback="nearest")
