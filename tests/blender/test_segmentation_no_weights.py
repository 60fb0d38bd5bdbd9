"""Geometric segmentation for meshes without weights (issue 12, DESIGN.md §1.4-1.5): the rigs
with their vertex groups removed (read first, for the reference only), scored against the argmax
of the artist's weights; and the procedural hand and animal with the real ray caster."""

import os
import pathlib

import numpy as np
import pytest

from blender_helpers import DATA

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _data(name):
    """A rig from tests/data, else from the shared data folder (RobotExpressive lives there)."""
    folders = [DATA, ROOT.parent / "shared" / "data", ROOT.parent.parent / "shared" / "data"]
    if os.environ.get("SIMPLEX_DATA"):
        folders.insert(0, pathlib.Path(os.environ["SIMPLEX_DATA"]))
    for folder in folders:
        if (folder / f"{name}.glb").is_file():
            return str(folder / f"{name}.glb")
    pytest.skip(f"{name}.glb not found (set SIMPLEX_DATA)")


# rig, mesh: (minimum agreement, maximum gross error), the targets; a face whose
# artist weights tie (segmentation_bench.TIE) is scored right for either bone.
TARGETS = {
    ("RiggedSimple", None): (0.95, 0.01),
    ("CesiumMan", None): (0.85, 0.01),
    ("RobotExpressive", "Hand.L"): (0.75, 0.01),
    ("RobotExpressive", "Hand.R"): (0.75, 0.01),
    ("Fox", None): (0.75, 0.01),
    ("RiggedFigure", None): (0.75, 0.01),
}


@pytest.mark.parametrize(("rig", "mesh"), list(TARGETS),
                         ids=[f"{rig}-{mesh or 'skin'}" for rig, mesh in TARGETS])
def test_rig_without_weights_against_the_artists_weights(empty_scene, rig, mesh):
    from simplex_deform.bench import segmentation_bench

    row = segmentation_bench.measure_rig(_data(rig), mesh=mesh, weights=False)
    agreement, gross = TARGETS[(rig, mesh)]
    assert row["stray_islands"] == 0
    assert row["gross"] <= gross, f"gross {100 * row['gross']:.2f}%"
    assert row["agreement"] >= agreement, f"agreement {row['agreement']:.3f}"


def test_removing_the_vertex_groups_is_what_is_measured(empty_scene):
    """The no-weights row really has no weight hint: on the robot's hand the body's bones are
    candidates (31 of them outside the hand mesh), against 12 weighted bones with the hint."""
    from simplex_deform.bench import segmentation_bench

    path = _data("RobotExpressive")
    hinted = segmentation_bench.measure_rig(path, mesh="Hand.L", weights=True)
    bare = segmentation_bench.measure_rig(path, mesh="Hand.L", weights=False)
    assert hinted["active"] == 12 and bare["active"] == 43
    assert bare["report"].outside_bones == 31
    assert (bare["reference"] >= 0).all()  # the reference was read before the groups went


def test_procedural_hand_pieces_go_whole_to_their_own_finger(extension):
    from simplex_deform.bench import segmentation_bench

    row = segmentation_bench.measure_procedural("hand")
    owner, reference, pieces = row["owner"], row["reference"], row["pieces"]
    assert row["report"].pieces == 16 and row["report"].whole_pieces == 16
    for p in np.unique(pieces):
        assert (owner[pieces == p] == reference[pieces == p]).all(), f"piece {p} split/shifted"


def test_procedural_animal_leaf_end_captures_nothing_far(extension):
    from simplex_deform.bench import segmentation_bench

    row = segmentation_bench.measure_procedural("animal")
    (foot,) = row["extra"]
    body_and_head = row["reference"] <= 3  # body, head and ear bones
    assert not (row["owner"][body_and_head] == foot).any()
    assert row["gross"] == 0.0 and row["stray_islands"] == 0


def _mirror_gross_bound(row):
    """Least gross error (fraction of the area) of any segmentation symmetric under x -> -x:
    a face and its mirror image get mirror bones, so a pair whose references admit no bone X
    related to the one with mirror(X) related to the other has at least the smaller face wrong
    (pairs of faces that are exact mirror images; the rig's bones are)."""
    from scipy.spatial import cKDTree

    from simplex_deform.bench import segmentation_bench
    from simplex_deform.core import segmentation as seg
    from simplex_deform.core.mesh import triangulate_polygons

    flip = np.array([-1.0, 1.0, 1.0])
    corners, starts, totals = row["polygons"]
    tris, tri_face = triangulate_polygons(corners, starts, totals)
    centroids, areas = seg.face_centroids_and_areas(row["vertices"], tris, tri_face, len(starts))
    size = float(np.linalg.norm(np.ptp(row["vertices"], axis=0)))
    dist, twin = cKDTree(centroids).query(centroids * flip)
    sk = row["skeleton"]
    bone_dist, bone_twin = cKDTree(sk.heads).query(sk.heads * flip)
    assert bone_dist.max() < 1e-3 * size  # the rig is symmetric
    rel = segmentation_bench.related(sk.parents)
    ref = row["reference"]
    # A bone X gross-free for face f whose mirror bone is gross-free for f's twin.
    both = rel[ref] & rel[ref[twin]][:, bone_twin]
    stuck = ~both.any(axis=1) & (dist < 1e-4 * size) & (np.arange(len(ref)) < twin)
    return float(np.minimum(areas, areas[twin])[stuck].sum() / areas.sum())


def test_rigged_figure_misses_gross_by_the_argmax_only_on_a_tied_face(empty_scene):
    """RiggedFigure's artist weights are not mirror-symmetric: a torso face (1.94% of the area)
    is the right arm's by 0.60032 to the hips' 0.60026 and its mirror face the hips'. Scored
    against the bare argmax every mirror-symmetric segmentation has gross >= that bound > 1%;
    the face is a tie (within segmentation_bench.TIE), scored right for either bone, and then
    gross meets 1%."""
    from simplex_deform.bench import segmentation_bench

    row = segmentation_bench.measure_rig(_data("RiggedFigure"), weights=False)
    bound = _mirror_gross_bound(row)
    assert 0.019 < bound < 0.02
    assert bound <= row["strict"][1] <= bound + 0.002
    ties = row["tied"].sum(axis=1) > 1
    tied_area = row["areas"][ties].sum() / row["areas"].sum()
    assert tied_area < 0.02  # the tie rule frees two faces, not the torso
    assert row["strict"][1] - tied_area <= row["gross"] <= 0.01
    assert row["agreement"] >= TARGETS[("RiggedFigure", None)][0]


def test_a_tie_is_scored_right_for_either_bone():
    """Scoring: a face whose two largest summed weights are within TIE accepts either bone;
    beyond it only the argmax; gross errors count from every accepted bone's relatives."""
    from simplex_deform.bench import segmentation_bench as bench

    # Faces 0-2 are triangles over vertices 0-2, 3-5, 6-8; bones 0 <- 1, 2 <- 3 (two chains).
    weights = np.zeros((9, 4))
    weights[0:3, [0, 2]] = [0.5, 0.5 - 1e-5]  # tie of bones 0 and 2
    weights[3:6, [0, 2]] = [0.6, 0.4]  # bone 0
    weights[6:9, 3] = 1.0  # bone 3
    corners = np.arange(9)
    starts, totals = np.array([0, 3, 6]), np.full(3, 3)
    reference, tied = bench.weight_owner(weights, corners, starts, totals)
    assert reference.tolist() == [0, 0, 3]
    assert tied.sum(axis=1).tolist() == [2, 1, 1] and tied[0, 2]
    parents = np.array([-1, 0, -1, 2])
    areas = np.ones(3)
    owner = np.array([3, 2, 3])  # face 0 to the tied bone's child, face 1 to the other chain
    agree, gross = bench.scores(owner, reference, areas, parents, tied)
    assert agree == pytest.approx(1 / 3) and gross == pytest.approx(1 / 3)
    assert bench.scores(owner, reference, areas, parents) == pytest.approx((1 / 3, 2 / 3))
