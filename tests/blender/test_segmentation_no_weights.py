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


# rig, mesh: (minimum agreement, maximum gross error), the targets.
TARGETS = {
    ("RiggedSimple", None): (0.95, 0.01),
    ("CesiumMan", None): (0.85, 0.01),
    ("RobotExpressive", "Hand.L"): (0.75, 0.01),
    ("RobotExpressive", "Hand.R"): (0.75, 0.01),
    ("Fox", None): (0.75, 0.01),
    ("RiggedFigure", None): (0.75, 0.01),
}
# Measured misses (see README "Segmentation"): strict, so that meeting the target is noticed.
MISSES = {
    ("Fox", None): "agreement 0.7495 < 0.75 (gross 0.84% and islands met): the artist gives the "
                   "lower belly and the flanks over the legs' joints to the hip bone; its belly "
                   "region is cut off by the legs' and merges into the spine's",
    ("RiggedFigure", None): "gross 2.03% > 1% (agreement 0.770 and islands met): every "
                            "mirror-symmetric segmentation has gross >= 1.94% here (see "
                            "test_rigged_figure_..._symmetric_bound)",
}


def _cases():
    for key in TARGETS:
        marks = [pytest.mark.xfail(strict=True, reason=MISSES[key])] if key in MISSES else []
        yield pytest.param(*key, marks=marks, id=f"{key[0]}-{key[1] or 'skin'}")


@pytest.mark.parametrize(("rig", "mesh"), list(_cases()))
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


def test_rigged_figure_meets_the_agreement_and_misses_gross_only_by_its_symmetric_bound(
        empty_scene):
    """RiggedFigure's artist weights are not mirror-symmetric: a torso face (1.94% of the area)
    is the right arm's by 0.6003 to the hips' 0.6003 and its mirror face the hips'. Every
    mirror-symmetric segmentation therefore has gross >= that bound > 1%; ours has the
    agreement target."""
    from simplex_deform.bench import segmentation_bench

    row = segmentation_bench.measure_rig(_data("RiggedFigure"), weights=False)
    bound = _mirror_gross_bound(row)
    assert 0.019 < bound < 0.02
    assert bound <= row["gross"] <= bound + 0.002
    assert row["agreement"] >= TARGETS[("RiggedFigure", None)][0]
    assert row["stray_islands"] == 0
