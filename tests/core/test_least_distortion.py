"""`bench --least-distortion`'s solver (bench/least_distortion.py): local-global iterations that
minimise metrics.distortion with pinned vertices, on a tube kinked 60° between rigid ends."""

import numpy as np
import pytest

from simplex_deform.bench.least_distortion import jacobian_operator, least_distortion
from simplex_deform.core import metrics, shapes


@pytest.fixture(scope="module")
def kinked():
    """A tube (z in [0, 2]) whose upper half is turned 60° about the x axis through z = 1:
    rigid below 0.6 and above 1.4 (pinned), kinked at 1."""
    v, t = shapes.tube(rings=21, sides=16)
    c, s = np.cos(np.radians(60.0)), np.sin(np.radians(60.0))
    turn = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    centre = np.array([0.0, 0.0, 1.0])
    bent = np.where((v[:, 2] >= 1.0)[:, None], (v - centre) @ turn.T + centre, v)
    pinned = (v[:, 2] < 0.6) | (v[:, 2] > 1.4)
    return v, t, bent, pinned


def test_the_operator_measures_the_distortion(kinked, rng):
    v, t, bent, _ = kinked
    x = bent + 0.02 * rng.standard_normal(bent.shape)
    g, area, _ = jacobian_operator(v, t)
    jac = (g @ x).reshape(len(t), 2, 3).transpose(0, 2, 1)
    s = np.linalg.svd(jac, compute_uv=False)
    energy = (area * ((s - 1.0) ** 2).sum(axis=1)).sum() / area.sum()
    assert energy == pytest.approx(metrics.distortion(v, x, t), rel=1e-10)


def test_plain_iterations_never_raise_the_distortion_and_keep_the_pins(kinked):
    v, t, bent, pinned = kinked
    values = [metrics.distortion(v, bent, t)]
    for k in (1, 2, 4, 8, 16):
        x = least_distortion(v, t, bent, pinned, iterations=k)
        assert np.array_equal(x[pinned], bent[pinned])
        values.append(metrics.distortion(v, x, t))
    assert all(b <= a + 1e-12 for a, b in zip(values, values[1:], strict=False))
    assert values[-1] < values[0] / 10  # 0.073 -> 0.003


def test_smooth_rotations_keep_the_surface_from_crumpling(kinked):
    v, t, bent, pinned = kinked
    plain = least_distortion(v, t, bent, pinned, iterations=32)
    smooth = least_distortion(v, t, bent, pinned, smoothness=4.0, iterations=32)
    assert metrics.fold_overs(v, plain, t) >= 10
    assert metrics.fold_overs(v, smooth, t) == 0
    assert metrics.distortion(v, smooth, t) < metrics.distortion(v, bent, t) / 3


def test_the_volume_is_held_when_asked(kinked):
    v, t, bent, pinned = kinked
    rest_volume = metrics.volume(v, t)
    free = least_distortion(v, t, bent, pinned, smoothness=4.0, iterations=20)
    held = least_distortion(v, t, bent, pinned, smoothness=4.0, volume=rest_volume,
                            iterations=20)
    assert metrics.volume(free, t) / rest_volume < 0.97  # 0.946
    assert metrics.volume(held, t) / rest_volume == pytest.approx(1.0, abs=1e-4)
