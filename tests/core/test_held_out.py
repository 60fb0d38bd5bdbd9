"""The third held-out study (README, Quality, "A third held-out study"): structures the defaults
were not chosen on keep the issue's rule against linear blend skinning, measured on the
creature's own smooth weights: no more fold-overs, less distortion."""

import numpy as np
import pytest

from simplex_deform.bench.quality_bench import DEFAULTS, SD_VARIANTS
from simplex_deform.core import metrics, shapes
from simplex_deform.core.deformer import bind

from helpers import creature_owner, rigid_placement


def _against_lbs(creature, pose):
    """(folds, distortion) of the defaults and of LBS, and how far the vertices the rig gives
    wholly to one bone lie from its placement, for the defaults and for the rest mesh, over
    the mesh's size."""
    c = creature
    owner = creature_owner(c)
    transforms = shapes.pose_transforms(c.skeleton, c.names, c.poses[pose])
    ours = bind(c.vertices, c.triangles, owner, c.skeleton, **SD_VARIANTS[DEFAULTS]) \
        .deform(transforms)
    lbs = shapes.linear_blend(c.vertices, c.weights, transforms)
    rigid, placed = rigid_placement(c, transforms)
    size = np.linalg.norm(np.ptp(c.vertices, axis=0))
    off = [np.linalg.norm(x[rigid] - placed, axis=1).mean() / size for x in (ours, c.vertices)]
    return {name: (metrics.fold_overs(c.vertices, x, c.triangles),
                   metrics.distortion(c.vertices, x, c.triangles))
            for name, x in (("ours", ours), ("lbs", lbs))}, off


@pytest.mark.parametrize("build, pose", [
    (shapes.gapped_shoulder, "arm down 70°, elbow 100°"),  # bones not connected
    (shapes.low_poly_arm, "elbow 120°"),  # 8 vertices around the forearm
    (shapes.spider, "legs tucked 30/60/40°"),  # a joint with eight children
    (shapes.hunched_torso, "bow 30° ×2, neck 30°"),  # bones behind the body's middle
])
def test_the_defaults_beat_lbs_where_they_were_not_chosen(build, pose):
    measured, (off, off_at_rest) = _against_lbs(build(), pose)
    (folds, distortion), (lbs_folds, lbs_distortion) = measured["ours"], measured["lbs"]
    assert folds <= lbs_folds, measured
    assert distortion < lbs_distortion, measured
    # The skin follows the pose: what the rig gives wholly to one bone lies nearer its bone
    # than a third of the way back to where it was at rest.
    assert off < off_at_rest / 3.0, (off, off_at_rest)
