"""Solving a dense mesh on a decimated copy (core.proxy): the embedding that carries the full
mesh, the vertices a decimation keeps, and when a copy is not made."""

import numpy as np
import pytest

from simplex_deform.core import proxy, shapes
from simplex_deform.core.deformer import SimplexDeformer

from helpers import random_rigid


@pytest.fixture
def tubes():
    """A fine tube and a coarse one as its copy: the fine vertices lie off the copy's facets
    (an octagon's chords), so every offset is carried, not just the barycentrics."""
    fine = shapes.tube(rings=41, sides=32, radius=0.25, length=2.0)
    copy = shapes.tube(rings=11, sides=8, radius=0.25, length=2.0)
    return fine, copy


def test_the_embedding_gives_back_the_rest_mesh_and_moves_rigidly_with_its_copy(tubes, rng):
    (v, _), (cv, ct) = tubes
    e = proxy.embed(v, np.zeros(len(v), int), cv, ct, np.zeros(len(ct), int))
    assert np.abs(e.apply(cv) - v).max() < 1e-12
    assert e.matrix.getnnz(axis=1).max() <= 6  # three corners, and their normals
    m = random_rigid(rng)
    moved = e.apply(cv @ m[:, :3].T + m[:, 3])
    assert np.abs(moved - (v @ m[:, :3].T + m[:, 3])).max() < 1e-12


def test_the_embedding_follows_a_bent_copy_smoothly(tubes):
    """Bend the copy 90° about x at mid-length: the fine tube's vertices stay as near the bent
    copy's surface as they were to the straight one (the offsets are an octagon's sagittas,
    8% of the radius), and no edge is torn apart."""
    (v, t), (cv, ct) = tubes
    e = proxy.embed(v, np.zeros(len(v), int), cv, ct, np.zeros(len(ct), int))
    angle = np.clip(cv[:, 2] - 0.5, 0.0, 1.0) * np.pi / 2  # a smooth bend over z in 0.5..1.5
    radius = 1.0 / (np.pi / 2)
    bent = cv.copy()
    bent[:, 1] = np.where(cv[:, 2] < 0.5, cv[:, 1],
                          (radius + cv[:, 1]) * np.cos(angle) - radius)
    bent[:, 2] = np.where(cv[:, 2] < 0.5, cv[:, 2], 0.5 + (radius + cv[:, 1]) * np.sin(angle))
    x = e.apply(bent)
    edges = np.linalg.norm(x[t[:, 0]] - x[t[:, 1]], axis=1)
    rest_edges = np.linalg.norm(v[t[:, 0]] - v[t[:, 1]], axis=1)
    assert (edges / rest_edges).max() < 2.0  # no vertex left behind on the straight copy
    def off_surface(points, copy):
        host, bary = proxy.closest_on(points, copy, ct, np.arange(len(ct)))
        return np.linalg.norm(points - np.einsum("ki,kic->kc", bary, copy[ct[host]]), axis=1)

    assert off_surface(x, bent).max() < 2.0 * off_surface(v, cv).max()


def test_a_decimation_keeps_owner_boundaries_and_pins():
    v, t = shapes.tube(rings=5, sides=4, length=2.0)
    owner = np.where(v[t].mean(axis=1)[:, 2] < 1.0, 0, 1)
    keep = proxy.kept_vertices(len(v), t, owner, pins=[0])
    boundary = np.intersect1d(t[owner == 0], t[owner == 1])
    assert set(np.nonzero(keep)[0]) == set(boundary) | {0}


def test_a_mesh_within_solve_vertices_is_bound_as_it_is(tubes):
    (v, t), _ = tubes
    sk = shapes.chain_skeleton(2)

    def refuse(*_args):
        raise AssertionError("nothing to decimate")

    d = proxy.bind_decimated(v, t, shapes.nearest_bone_owner(v, t, sk), sk, refuse, len(v))
    assert isinstance(d, SimplexDeformer) and d.report.solve_vertices == 0
    rigid = proxy.bind_decimated(v, t, np.zeros(len(t), int), sk, refuse, 100)
    assert isinstance(rigid, SimplexDeformer)  # one bone owns it all: nothing bends


def test_a_copy_that_would_keep_most_of_the_mesh_is_not_made(tubes):
    """Owners alternating face by face make every vertex a boundary to keep: a copy would be
    the mesh again, slower, so the mesh is bound as it is."""
    (v, t), _ = tubes
    sk = shapes.chain_skeleton(2)

    def refuse(*_args):
        raise AssertionError("nothing worth decimating")

    owner = np.arange(len(t)) % 2
    d = proxy.bind_decimated(v, t, owner, sk, refuse, 100)
    assert isinstance(d, SimplexDeformer)


def test_a_point_is_not_held_by_a_triangle_folded_across_the_copy(monkeypatch):
    """A pleat in the copy (the surface runs on, folds back over itself and on again, as a
    decimation's slivers do): its folded triangles' corner normals lie across their faces,
    and a point held by one takes offset coefficients far above its offset's. The embedding
    hosts the points on the sound triangles instead: the coefficients stay those of a point
    on the surface, and the rest mesh still comes back exactly."""
    cv, ct = shapes.grid(nx=13, ny=6, width=1.2, height=0.5)
    column = np.round(cv[:, 0] / 0.1).astype(int)
    x = np.where(column <= 5, column * 0.1,
                 np.where(column <= 7, 0.5 - (column - 5) * 0.08, 0.34 + (column - 7) * 0.1))
    z = np.where(column <= 5, 0.0, np.where(column <= 7, (column - 5) * 0.02, 0.04))
    cv = np.column_stack([x, cv[:, 1], z])
    points = cv[ct].mean(axis=1) + [0.0, 0.0, 0.003]  # just above every copy triangle
    piece, copy_piece = np.zeros(len(points), int), np.zeros(len(ct), int)
    held = proxy.embed(points, piece, cv, ct, copy_piece)
    assert (~proxy._sound(cv, ct, held.normals(cv))).sum() >= 10  # the pleat's triangles
    assert np.abs(held.apply(cv) - points).max() < 1e-12
    assert np.abs(held.matrix.data).max() < 1.5
    monkeypatch.setattr(proxy, "SOUND_NORMAL", -2.0)  # every triangle may host
    loose = proxy.embed(points, piece, cv, ct, copy_piece)
    assert np.abs(loose.matrix.data).max() > 4.0


def test_a_point_is_held_by_its_own_owners_surface_where_another_is_nearer():
    """Two owners' sheets of one piece, 0.01 apart (an arm's underside over the body): the
    fine points of the lower one bulge up to 0.008 off its flat copy, nearer the upper sheet's
    copy. Held by their own owner's surface, they stay put when the upper sheet moves; by the
    nearest surface of the piece, they would go with it."""
    grid, grid_t = shapes.grid(nx=6, ny=6, width=1.0, height=1.0)
    upper = grid + [0.0, 0.0, 0.01]
    cv = np.concatenate([grid, upper])
    ct = np.concatenate([grid_t, grid_t + len(grid)])
    copy_owner = np.repeat([0, 1], len(grid_t))
    fine, _ = shapes.grid(nx=21, ny=21, width=1.0, height=1.0)
    r2 = ((fine[:, 0] - 0.5) ** 2 + fine[:, 1] ** 2) / 0.25
    fine[:, 2] = 0.008 * np.clip(1.0 - r2, 0.0, 1.0)  # a bump under the upper sheet
    point_owner = np.zeros(len(fine), int)
    pieces = np.zeros(len(fine), int), np.zeros(len(ct), int)
    moved = cv.copy()
    moved[len(grid):] += [0.0, 0.0, 0.3]  # the upper sheet lifts away
    own = proxy.embed(fine, pieces[0], cv, ct, pieces[1], point_owner=point_owner,
                      copy_owner=copy_owner)
    assert np.abs(own.apply(cv) - fine).max() < 1e-12
    assert np.abs(own.apply(moved) - fine).max() < 1e-12
    nearest = proxy.embed(fine, pieces[0], cv, ct, pieces[1])
    assert np.abs(nearest.apply(moved) - fine).max() > 0.1  # the bump's top went along


def test_a_point_inside_a_long_triangle_is_held_by_it_beside_small_ones():
    """A flat face the decimation covered with one long triangle, small triangles beside its
    corner: the points inside it near that corner are nearer the small ones' centroids than
    its own. Sampled over its area, the long triangle holds them, by barycentrics alone; by
    centroids, the small ones held them by extrapolation (weights far outside 0..1)."""
    small, small_t = shapes.grid(nx=9, ny=9, width=0.2, height=0.2)
    small = small + [1.0, 0.1, 0.0]  # [1, 1.2] x [0, 0.2], beside the long one's corner
    cv = np.concatenate([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], small])
    ct = np.concatenate([[[0, 1, 2]], small_t + 3])
    points = np.array([[0.9, 0.05, 0.0], [0.85, 0.1, 0.0], [0.95, 0.02, 0.0]])
    e = proxy.embed(points, np.zeros(3, int), cv, ct, np.zeros(len(ct), int))
    assert np.abs(e.apply(cv) - points).max() < 1e-12
    m = e.matrix.tocsr()
    for row in range(3):
        cols = m.indices[m.indptr[row]:m.indptr[row + 1]]
        weights = m.data[m.indptr[row]:m.indptr[row + 1]]
        assert set(cols[cols < len(cv)]) <= {0, 1, 2}
        assert weights.min() >= -1e-12 and weights.max() <= 1.0 + 1e-12


def _twisted_tube(rings, sides, radius=0.25, length=2.0):
    """A tube whose every ring is turned half a side from the last: no edge runs along it, so a
    path along its edges zig-zags (a decimated copy's long, irregular edges)."""
    v, t = shapes.tube(rings=rings, sides=sides, radius=radius, length=length)
    ring = np.round(v[:, 2] / length * (rings - 1))
    turn = np.where(np.arange(len(v)) < rings * sides, ring * np.pi / sides, 0.0)
    x, y = v[:, 0].copy(), v[:, 1].copy()
    v[:, 0], v[:, 1] = np.cos(turn) * x - np.sin(turn) * y, np.sin(turn) * x + np.cos(turn) * y
    return v, t


def _vertex_h(v, t, distance=None):
    """Each vertex's blend parameter h at the tube's joint (bands.limb_bands, a corner's own)."""
    from simplex_deform.core import bands

    sk = shapes.chain_skeleton(2)
    owner = shapes.nearest_bone_owner(v, t, sk)
    piece = np.zeros(len(t), np.int64)
    joints = bands.face_joints(sk.parents, owner, piece)
    s = bands.limb_bands(v, t, owner, piece, sk, joints, 2.5, "joint", distance=distance)
    h = (v[:, 2] > 1.0).astype(float)
    h[t.ravel()[s.point]] = s.h
    return h


def test_a_copys_bands_are_measured_on_the_mesh_it_was_made_from():
    """Along a coarse mesh's irregular edges the band's surface distances come out longer
    than on the fine mesh, and its blend parameters off (RiggedFigure's copy: 0.38% of the
    size off solving every vertex). Measured on the fine mesh (proxy.FinerSurface), each copy
    vertex gets the fine mesh's h at its nearest vertex (RiggedFigure 0.08%)."""
    from scipy.spatial import cKDTree

    fine = shapes.tube(rings=161, sides=96)  # edges along the tube: distances along it exact
    copy = _twisted_tube(41, 24)
    near = cKDTree(fine[0]).query(copy[0])[1]
    expected = _vertex_h(*fine)[near]
    own = np.abs(_vertex_h(*copy) - expected)
    measured = np.abs(_vertex_h(*copy, distance=proxy.FinerSurface(*fine)) - expected)
    assert own.mean() > 0.015 and own.max() > 0.05  # the zig-zag's longer paths
    assert measured.mean() < 0.25 * own.mean() and measured.max() < 0.03
