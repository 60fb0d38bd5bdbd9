"""Segmentation (DESIGN.md §1.4) on procedural meshes, with an independent crossing counter."""

import numpy as np
import pytest

from simplex_deform.core import segmentation as seg
from simplex_deform.core import shapes
from simplex_deform.core.skeleton import Skeleton, skeleton_from_joints

from helpers import as_polygons, brute_force_crossings, merge_meshes


def _centroids(v, t):
    return v[t].mean(axis=1)


def _no_crossings(origins, ends):
    return np.zeros(len(origins), dtype=np.int64)


def test_two_bone_tube_splits_at_the_joint_plane():
    v, t = shapes.tube(rings=21, sides=12)
    sk = shapes.chain_skeleton(2)
    owner, report = seg.segment(v, as_polygons(t), sk, crossings=brute_force_crossings(v, t))
    z = _centroids(v, t)[:, 2]
    assert (owner[z < 1.0] == 0).all() and (owner[z > 1.0] == 1).all()
    assert report.by_geodesic == 0 and report.merged_islands == 0


def _torso_and_arm():
    torso = shapes.tube(rings=21, sides=16, radius=0.3, length=2.0)
    arm_v, arm_t = shapes.tube(rings=13, sides=10, radius=0.1, length=1.2)
    arm_v = arm_v + [0.55, 0.0, 0.4]  # hanging beside the torso, z from 0.4 to 1.6
    v, t = merge_meshes(torso, (arm_v, arm_t))
    # The torso bone along its axis; a short arm bone at the top of the arm, pointing down.
    sk = Skeleton([[0, 0, 0], [0.55, 0, 1.6]], [[0, 0, 2.0], [0.55, 0, 1.2]], [-1, 0])
    arm_faces = np.arange(len(torso[1]), len(t))
    return v, t, sk, arm_faces


def test_an_arm_face_beside_the_torso_goes_to_the_arm_through_the_penalty():
    v, t, sk, arm_faces = _torso_and_arm()
    c = _centroids(v, t)
    # Inner side of the arm's lower end: nearer the torso bone (0.45) than the arm bone (0.7).
    probe = arm_faces[(c[arm_faces, 0] < 0.5) & (c[arm_faces, 2] < 0.6) &
                      (c[arm_faces, 2] > 0.45)]
    assert len(probe)
    tail = sk.tails[1]
    assert (np.linalg.norm(c[probe] - tail, axis=1) > np.abs(c[probe, 0]) + 0.1).all()
    owner, _ = seg.segment(v, as_polygons(t), sk, delta=0.8,
                           crossings=brute_force_crossings(v, t))
    assert (owner[probe] == 1).all()
    assert (owner[arm_faces] == 1).mean() > 0.99
    # Without the crossing count the same faces go to the torso: the penalty is what decides
    # (per face: before island merging and the loose-piece rule, which would also pull them
    # back).
    blind, _ = seg.segment(v, as_polygons(t), sk, delta=0.8, crossings=_no_crossings,
                           merge=False, whole_pieces=False)
    assert (blind[probe] == 0).all()


@pytest.mark.parametrize("fallback", ["domain", "geodesic"])
def test_a_face_outside_every_domain_goes_to_the_nearer_side_of_the_gap(fallback):
    v, t = shapes.tube(rings=41, sides=12)
    # A gap between the two bones' segments: faces with 0.9 < z < 1.1 are in neither domain.
    sk = Skeleton([[0, 0, 0.0], [0, 0, 1.1]], [[0, 0, 0.9], [0, 0, 2.0]], [-1, 0])
    owner, report = seg.segment(v, as_polygons(t), sk, crossings=brute_force_crossings(v, t),
                                fallback=fallback)
    z = _centroids(v, t)[:, 2]
    gap = (z > 0.9) & (z < 1.1)
    assert report.by_clear_line == 0
    assert report.by_geodesic == (int(gap.sum()) if fallback == "geodesic" else 0)
    assert (owner[gap & (z < 0.98)] == 0).all() and (owner[gap & (z > 1.02)] == 1).all()


def test_locked_faces_keep_their_owner():
    v, t = shapes.tube(rings=21, sides=12)
    sk = shapes.chain_skeleton(2)
    z = _centroids(v, t)[:, 2]
    x = _centroids(v, t)[:, 0]
    locked = (z > 0.2) & (z < 0.4) & (x > 0)  # a patch on bone 0's side, locked to bone 1
    owner, report = seg.segment(v, as_polygons(t), sk, crossings=brute_force_crossings(v, t),
                                locked=locked, locked_owner=np.ones(len(t), dtype=np.int64))
    assert (owner[locked] == 1).all()
    assert (owner[~locked & (z < 1.0)] == 0).all()
    assert report.locked == int(locked.sum())


def test_stray_islands_merge_into_the_surrounding_bone():
    v, t = shapes.tube(rings=21, sides=12)
    adjacency = seg.face_adjacency(*as_polygons(t), len(t))
    z = _centroids(v, t)[:, 2]
    owner = (z > 1.0).astype(np.int64)
    owner[np.argmin(np.abs(z - 0.5))] = 1  # one face of bone 1 inside bone 0's region
    assert seg.count_islands(owner, adjacency, 2).tolist() == [1, 2]
    merged, count = seg.merge_islands(owner, adjacency, np.ones(len(t)), np.zeros(len(t), bool))
    assert count == 1 and seg.count_islands(merged, adjacency, 2).tolist() == [1, 1]
    assert (merged == (z > 1.0)).all()



def test_stray_island_joins_a_related_bone_before_a_longer_border():
    # Along a tube: bone 2 (a child of bone 0) at the bottom, bone 0, bone 3 (a child of bone
    # 1, related to neither 0 nor 2), bone 1 at the top. One face of bone 2 inside bone 3's ring,
    # on bone 0's edge: two of its edges border bone 3, one borders bone 0.
    v, t = shapes.tube(rings=21, sides=12)
    adjacency = seg.face_adjacency(*as_polygons(t), len(t))
    z = _centroids(v, t)[:, 2]
    owner = np.select([z < 0.2, z < 0.5, z < 1.0], [2, 0, 3], 1)
    band = np.nonzero(owner == 3)[0]
    island = band[np.argmin(z[band])]
    owner[island] = 2
    parents = np.array([-1, 0, 0, 1])
    assert set(owner[adjacency[island].indices].tolist()) == {0, 3}
    plain, _ = seg.merge_islands(owner, adjacency, np.ones(len(t)), np.zeros(len(t), bool))
    assert plain[island] == 3  # the longest border
    merged, count = seg.merge_islands(owner, adjacency, np.ones(len(t)), np.zeros(len(t), bool),
                                      parents=parents)
    assert count == 1 and merged[island] == 0  # bone 2's parent
    assert (np.delete(merged, island) == np.delete(owner, island)).all()
    assert seg.related_bones(parents).tolist() == [
        [False, True, True, False], [True, False, True, True],
        [True, True, False, False], [False, True, False, False]]


def test_a_branching_bone_reaches_each_childs_joint_from_its_segment():
    # Hips (0) pointing up at the spine (1), legs (2, 3) hanging from joints beside and below
    # the hips' head, one beside its middle (4); the spine has one child (5), which gets nothing.
    heads = [[0, 0, 1.0], [0, 0, 1.4], [0.2, 0, 0.9], [-0.2, 0, 0.9], [0.3, 0, 1.2],
             [0, 0, 1.8]]
    tails = [[0, 0, 1.4], [0, 0, 1.8], [0.2, 0, 0.0], [-0.2, 0, 0.0], [0.6, 0, 1.2],
             [0, 0, 2.2]]
    sk = Skeleton(heads, tails, [-1, 0, 0, 0, 0, 1])
    h, t, bone = seg.branch_segments(sk, np.ones(6, bool))
    assert bone.tolist() == [0, 0, 0]  # the spine's head is the hips' tail: no extra segment
    np.testing.assert_allclose(t, [[0.2, 0, 0.9], [-0.2, 0, 0.9], [0.3, 0, 1.2]])
    np.testing.assert_allclose(h, [[0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.2]])  # nearest points
    # An inactive leg is no branch; with one child left beside the segment, none at all.
    _, _, bone = seg.branch_segments(sk, np.array([1, 1, 0, 0, 1, 1], bool))
    assert bone.tolist() == [0]
    _, _, bone = seg.branch_segments(sk, np.array([1, 0, 0, 0, 1, 1], bool))
    assert bone.tolist() == []


def test_a_pelvis_owns_the_skin_between_its_legs_joints():
    # A wide closed trunk: the hips bone up the middle, legs from joints at the sides below its
    # head. The middle of the trunk's bottom, between the legs' joints, goes partly to the hips
    # (they reach those joints); without the branches every face of it goes to a leg.
    v, t = shapes.tube(rings=13, sides=16, radius=0.5, length=1.2)
    sk = Skeleton([[0, 0, 0.5], [0.3, 0, 0.3], [-0.3, 0, 0.3]],
                  [[0, 0, 1.2], [0.3, 0, -0.6], [-0.3, 0, -0.6]], [-1, 0, 0])
    c = _centroids(v, t)
    bottom = (c[:, 2] < 0.3) & (np.abs(c[:, 0]) < 0.1)
    owner, _ = seg.segment(v, as_polygons(t), sk, crossings=brute_force_crossings(v, t),
                           merge=False, whole_pieces=False)
    plain, _ = seg.segment(v, as_polygons(t), sk, crossings=brute_force_crossings(v, t),
                           merge=False, whole_pieces=False, branches=False)
    assert bottom.sum() == 16
    assert not (plain[bottom] == 0).any() and (owner[bottom] == 0).sum() >= 4

def test_segments_from_imported_joints():
    # A root joint sitting on the hips, hips with a spine and a leg, a leaf head: tails guessed
    # along +Y by an importer, as glTF rigs come in.
    heads = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.5], [0.2, 0, 1.0], [0, 0, 2.0]])
    tails = heads + [0, 0.1, 0]
    parents = [-1, 0, 1, 1, 2]
    points = np.array([[0, 0, 2.0 + s] for s in np.linspace(0, 0.3, 20)])
    sk, active = skeleton_from_joints(heads, tails, parents, points=points)
    assert active.tolist() == [False, True, True, True, True]
    np.testing.assert_allclose(sk.tails[1], heads[2])  # hips -> the spine (largest subtree)
    np.testing.assert_allclose(sk.tails[2], heads[4])  # spine -> the head joint
    # The leaf continues its parent's direction, as far as the points beyond it reach.
    assert np.allclose(sk.axes[4], [0, 0, 1]) and 0.25 < sk.lengths[4] <= 0.3
    assert (sk.lengths > 0).all()


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan])
def test_delta_must_be_a_positive_length(bad):
    v, t = shapes.tube(rings=5, sides=6)
    with pytest.raises(seg.InvalidInputError, match="delta"):
        seg.segment(v, as_polygons(t), shapes.chain_skeleton(2), crossings=_no_crossings,
                    delta=bad)


def test_renamed_bones_are_found_by_their_rest_joints():
    """A stored owner table follows bones renamed in the rig by their rest head and tail: a
    plain rename, two bones that swapped names, and nothing for the bones listed in another
    order, a bone deleted and another
    added elsewhere, an entry without joints, or two entries on one bone."""
    from simplex_deform.core.ownership import renamed_bones

    joints = np.array([[0, 0, 0, 0, 0, 1], [0, 0, 1, 0, 0, 2], [0, 0, 2, 0, 0, 3]], float)
    old = ["hip", "knee", "ankle"]
    assert renamed_bones(old, joints, ["hip", "shin", "ankle"], joints, 1e-6) == \
        {"knee": "shin"}
    assert renamed_bones(old, joints, ["knee", "hip", "ankle"], joints, 1e-6) == \
        {"hip": "knee", "knee": "hip"}
    assert renamed_bones(old, joints, ["knee", "hip", "ankle"], joints[[1, 0, 2]], 1e-6) == {}
    moved = joints.copy()
    moved[1, 3:] = (0, 1, 2)  # "knee" deleted, "new" added with another tail
    assert renamed_bones(old, joints, ["hip", "new", "ankle"], moved, 1e-6) == {}
    assert renamed_bones(old, np.zeros_like(joints), ["hip", "shin", "ankle"], joints,
                         1e-6) == {}
    assert renamed_bones(old, joints[[0, 0, 2]], ["a", "b", "ankle"], joints, 1e-6) == {}
