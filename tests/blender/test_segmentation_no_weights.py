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
    ("Fox", None): "agreement 0.741 < 0.75 (gross 0.84% and islands met): the artist gives the "
                   "upper thighs and lower belly to the hip bone, nearer to the legs' bones",
    ("RiggedFigure", None): "gross 2.03%, agreement 0.683: every mirror-symmetric segmentation has "
                            "gross >= 1.94% here (face 136, 1.94% of the area, is the right "
                            "arm's by 0.6003 to the hips' 0.6003, its mirror face the hips'; no "
                            "bone is related to both); the chest bone Node_11 gets no face",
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
