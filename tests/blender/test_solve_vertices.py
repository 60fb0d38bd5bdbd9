"""Solve Vertices (core.proxy): a dense mesh is solved on a decimated copy that keeps every
owner boundary, and the full mesh follows the copy's surface. Against every vertex solved it
stays within the issue's bound, 0.5% of the mesh's size, on every frame."""

import importlib
import subprocess
import sys

import bmesh
import bpy
import numpy as np
from mathutils import Matrix

from blender_helpers import (
    bind,
    blender_bone_maps,
    evaluated_positions,
    import_rig,
    rest_positions,
)


def run(*args):
    """The command line in a fresh process (tests/blender/test_cli.py's way)."""
    done = subprocess.run([sys.executable, "-m", "simplex_deform", *map(str, args)],
                          capture_output=True, text=True, timeout=600)
    return done.returncode, done.stdout, done.stderr


def _dense_cesium_man(levels=2):
    """CesiumMan merged at its seams and each triangle split in four `levels` times, smoothing
    the new vertices onto a rounder surface than the shipped facets (37k vertices at 2)."""
    obj, arm = import_rig("CesiumMan")
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.remove_doubles(bm, verts=bm.verts, dist=1e-4)
    for _ in range(levels):
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=1, use_grid_fill=True, smooth=1.0)
    bm.to_mesh(obj.data)
    bm.free()
    return obj, arm


def _frames(obj, frames):
    out = []
    for f in frames:
        bpy.context.scene.frame_set(f)
        out.append(evaluated_positions(obj))
    return np.stack(out)


def test_a_dense_mesh_solved_on_its_copy_stays_within_half_a_percent(empty_scene):
    obj, arm = _dense_cesium_man()
    s = obj.simplex_deform
    s.solve_vertices = 12000  # a copy for 37k vertices (the default's copies begin at 60k)
    assert bind(obj, arm) == {"FINISHED"}
    copy = s.status_solve_vertices
    assert abs(copy - s.solve_vertices) < 0.05 * s.solve_vertices
    frames = range(1, 60, 6)
    on_copy = _frames(obj, frames)
    s.solve_vertices = 0  # every vertex: the binding is made again
    bpy.context.scene.frame_set(2)
    assert s.status_solve_vertices == 0 and s.last_error == ""
    full = _frames(obj, frames)
    size = np.linalg.norm(np.ptp(rest_positions(obj), axis=0))
    deviation = np.linalg.norm(on_copy - full, axis=2).max(axis=1) / size
    assert np.abs(full - rest_positions(obj)).max() > 0.05 * size  # the walk moves it
    assert deviation.max() < 0.005, deviation
    # No pleats: no edge stretches much more than the full solve stretches any (points held
    # by small triangles beside the long one they lie in stretched edges 1.80x here, against
    # the full solve's 1.29x; 2.97 against 1.25x on the 150k mesh's head).
    edges = np.empty(2 * len(obj.data.edges), np.int64)
    obj.data.edges.foreach_get("vertices", edges)
    edges = edges.reshape(-1, 2)
    rest = rest_positions(obj)

    def stretch(x):
        return (np.linalg.norm(x[:, edges[:, 0]] - x[:, edges[:, 1]], axis=2)
                / np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)).max()

    assert stretch(on_copy) < 1.25 * stretch(full), (stretch(on_copy), stretch(full))
    print(f"dense CesiumMan: {len(obj.data.vertices)} vertices on a copy of {copy}, "
          f"worst frame {100 * deviation.max():.2f}% off")


def test_a_copy_decimated_in_parts_is_one_surface_again(empty_scene, extension):
    """A copy more than PRESPLIT times smaller is decimated in parts first, in parallel (the
    (piece, owner) regions, the big ones cut in slabs), then as a whole: the parts join again
    where they were cut, so the copy is as connected as the mesh, and every vertex where two
    owners meet is a vertex of the copy, where it was (one 1 in its embedding's row). Each
    copy triangle keeps its owner through the decimation, so the copy's owners meet at those
    vertices and nowhere else (owners found by nearest triangle met at 116 -> 142 vertices
    at RiggedFigure's neck)."""
    proxy = importlib.import_module(extension.__name__ + ".simplex_deform.core.proxy")
    meshlib = importlib.import_module(extension.__name__ + ".simplex_deform.core.mesh")
    registry = importlib.import_module(extension.__name__ + ".simplex_deform.blender.registry")
    obj, arm = _dense_cesium_man()
    s = obj.simplex_deform
    s.solve_vertices = 5000
    assert len(obj.data.vertices) > proxy.PRESPLIT * s.solve_vertices
    assert bind(obj, arm) == {"FINISHED"}
    deformer = registry.get(obj).deformer
    copy = deformer.copy
    assert abs(len(copy.rest) - 5000) < 250
    pieces = meshlib.connected_components(len(deformer.rest), deformer.triangles)[0]
    assert meshlib.connected_components(len(copy.rest), copy.triangles)[0] == pieces
    face_owner = np.empty(len(obj.data.polygons), np.int32)
    obj.data.attributes["simplex_bone"].data.foreach_get("value", face_owner)
    keep = proxy.kept_vertices(len(deformer.rest), deformer.triangles,
                               face_owner[deformer.triangle_face])
    rows = deformer.embedding.matrix[np.nonzero(keep)[0]]
    assert keep.sum() > 500 and (rows.getnnz(axis=1) == 1).all() and np.all(rows.data == 1.0)
    copy_keep = proxy.kept_vertices(len(copy.rest), copy.triangles, deformer.copy_owner)
    assert set(np.nonzero(copy_keep)[0]) == set(rows.indices)


def test_a_small_rigid_piece_beside_a_dense_skin_stays_exactly_on_its_bone(empty_scene):
    """A cube (an eye, a button) in the same mesh, weighed wholly on the head bone: too small
    to decimate, solved as it is, one bone's: exactly that bone's motion on every frame."""
    obj, arm = _dense_cesium_man()
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    first = len(bm.verts)
    bmesh.ops.create_cube(bm, size=0.05, matrix=Matrix.Translation((0.0, 0.0, 1.6)))
    bm.to_mesh(obj.data)
    bm.free()
    cube = np.arange(first, len(obj.data.vertices))
    head = max(arm.data.bones, key=lambda b: b.head_local.z).name  # the topmost bone
    for group in obj.vertex_groups:
        group.remove(cube.tolist())
    obj.vertex_groups[head].add(cube.tolist(), 1.0, "REPLACE")
    obj.simplex_deform.solve_vertices = 12000
    assert bind(obj, arm) == {"FINISHED"}
    assert obj.simplex_deform.status_solve_vertices > 0
    rest = rest_positions(obj)[cube]
    for f in (10, 30, 50):
        bpy.context.scene.frame_set(f)
        m = blender_bone_maps(obj, arm, [head])[0]
        expected = rest @ m[:, :3].T + m[:, 3]
        assert np.abs(evaluated_positions(obj)[cube] - expected).max() < 1e-5


def test_pins_on_a_dense_mesh_are_kept_by_the_copy_and_stay_put(empty_scene):
    """Pinned vertices survive the decimation where they are, so a pin at rest stays exactly
    at rest while the walk moves everything else."""
    obj, arm = _dense_cesium_man()
    s = obj.simplex_deform
    s.solve_vertices, s.pin_target = 12000, "REST"
    rest = rest_positions(obj)
    feet = np.nonzero(rest[:, 2] < np.percentile(rest[:, 2], 0.5))[0]  # the lowest soles
    group = obj.vertex_groups.new(name=s.pin_group)
    group.add(feet.tolist(), 1.0, "REPLACE")
    assert bind(obj, arm) == {"FINISHED"}
    assert s.status_solve_vertices > 0
    size = np.linalg.norm(np.ptp(rest, axis=0))
    for f in (10, 30, 50):
        bpy.context.scene.frame_set(f)
        x = evaluated_positions(obj)
        assert np.abs(x[feet] - rest[feet]).max() < 1e-6 * size
        assert np.abs(x - rest).max() > 0.05 * size


def test_a_saved_file_solved_on_a_copy_plays_renders_and_binds_again(empty_scene, tmp_path):
    """The copy is made again whenever the binding is (a file opened, a Bind pressed again, a
    render or bake from the command line). Decimating in the user's scene ran the depsgraph
    handlers, which bound the mesh again from inside its own bind: none of these returned."""
    obj, arm = _dense_cesium_man()
    obj.simplex_deform.solve_vertices = 12000
    assert bind(obj, arm) == {"FINISHED"}
    name = obj.name
    path = tmp_path / "dense.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    obj = bpy.data.objects[name]
    rest = rest_positions(obj)
    bpy.context.scene.frame_set(30)  # the binding is rebuilt here, copy and all
    s = obj.simplex_deform
    assert s.last_error == "" and s.status_solve_vertices > 0
    assert [sc.name for sc in bpy.data.scenes] == ["Scene"]  # the copy's scene is gone
    moved = evaluated_positions(obj)
    assert np.isfinite(moved).all() and np.abs(moved - rest).max() > 0.05 * np.ptp(rest).max()
    assert bind(obj) == {"FINISHED"}  # bound again, while bound
    code, _, err = run("render", path, "--frames", "30:30", "--out", tmp_path / "frames")
    assert code == 0, err
    assert (tmp_path / "frames" / "frame_0030.png").exists()


def test_the_copy_is_anchored_where_the_mesh_is(empty_scene):
    """The procedural hand's palm is symmetric: decimated, its copy chose its anchor on the
    other face of the palm, and the fist, which turns the palm, landed the whole hand 0.60%
    of its size off solving every vertex. The copy is now pinned at the mesh's own anchor
    (core.deformer.piece_anchors): 0.15% (measured)."""
    from simplex_deform.bench import quality_bench as qb
    from simplex_deform.core import shapes

    creature = shapes.hand()
    obj, arm = qb.creature_objects(creature, "Hand")
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=1, use_grid_fill=True)
    bm.to_mesh(obj.data)
    bm.free()
    s = obj.simplex_deform
    s.solve_vertices = 15000  # 45k vertices: three times that
    assert bind(obj, arm) == {"FINISHED"}
    assert abs(s.status_solve_vertices - 15000) < 500
    qb.set_creature_pose(arm, creature, creature.poses["fist 90° ×3"])
    on_copy = evaluated_positions(obj)
    s.solve_vertices = 0
    bpy.context.view_layer.update()
    assert s.status_solve_vertices == 0 and s.last_error == ""
    full = evaluated_positions(obj)
    size = np.linalg.norm(np.ptp(rest_positions(obj), axis=0))
    deviation = np.linalg.norm(on_copy - full, axis=1).max() / size
    assert np.abs(full - rest_positions(obj)).max() > 0.1 * size  # the fist moves it
    assert deviation < 0.003, deviation


def test_pins_held_at_rest_against_the_walk_keep_their_neighbourhood(empty_scene):
    """A new user pinned CesiumMan's soles at rest (150k vertices) through its walk, which
    carries the body away from them: the copy was 1.07% of the size off solving every vertex
    near the soles. The mesh within 2% of the size of such pins is kept on the copy
    (core.proxy.PIN_NEIGHBOURHOOD): 0.20% (measured)."""
    obj, arm = _dense_cesium_man(levels=3)
    rest = rest_positions(obj)
    world = rest @ np.array(obj.matrix_world)[:3, :3].T + np.array(obj.matrix_world)[:3, 3]
    low = np.nonzero(world[:, 2] < world[:, 2].min() + 0.02 * np.ptp(world[:, 2]))[0]
    middle = np.median(world[low, 0])
    soles = np.concatenate([side[np.argsort(world[side, 2])][:8] for side in
                            (low[world[low, 0] <= middle], low[world[low, 0] > middle])])
    group = obj.vertex_groups.new(name="soles")
    group.add(soles.tolist(), 1.0, "REPLACE")
    s = obj.simplex_deform
    s.pin_group, s.pin_target = "soles", "REST"
    assert bind(obj, arm) == {"FINISHED"}
    assert s.status_solve_vertices > 0
    frames = range(4, 60, 8)
    on_copy = _frames(obj, frames)
    s.solve_vertices = 0
    bpy.context.scene.frame_set(2)
    assert s.status_solve_vertices == 0 and s.last_error == ""
    full = _frames(obj, frames)
    size = np.linalg.norm(np.ptp(rest, axis=0))
    assert np.abs(full[:, soles] - rest[soles]).max() < 1e-6 * size  # held at rest
    deviation = np.linalg.norm(on_copy - full, axis=2).max() / size
    assert deviation < 0.005, deviation


def test_slivers_left_by_the_collapse_are_rotated_away_inside_one_owner(extension):
    """The copy's last pass rotates an edge of a sliver (a triangle with an angle wider than
    core.mesh.SLIVER_ANGLE) toward better triangles, only between two faces of one label (one
    owner's region) that lie nearly in one plane: a thin rhombus split along its long diagonal gets
    its short one; split across two owners, folded across a crease, or already well shaped,
    it is left as it is (rotating well shaped triangles too moved the procedural hand split
    flat from 0.20% to 2.5% of its size off solving every vertex). The procedural hand
    smoothed to 182k vertices went 4.3 -> 3.1% (README, Solve Vertices)."""
    decimate = importlib.import_module(extension.__name__ + ".simplex_deform.blender.decimate")
    pieces = {  # name: (the far corners' offsets across the long diagonal, labels)
        "sliver": (((0.0, 0.1, 0.0), (0.0, -0.1, 0.0)), (0, 0)),
        "two owners": (((0.0, 0.1, 0.0), (0.0, -0.1, 0.0)), (0, 1)),
        "crease": (((0.0, 0.1, 0.06), (0.0, -0.1, 0.0)), (0, 0)),
        "well shaped": (((0.0, 0.7, 0.0), (0.0, -0.7, 0.0)), (0, 0)),  # 110° at most
    }
    vertices, triangles, labels = [], [], []
    for k, ((up, down), label) in enumerate(pieces.values()):
        base = np.array([0.0, 0.0, 5.0 * k])
        first = len(vertices)
        vertices += [base + (-1.0, 0.0, 0.0), base + (1.0, 0.0, 0.0), base + up, base + down]
        triangles += [(first, first + 1, first + 2), (first + 1, first, first + 3)]
        labels += label
    mesh = bpy.data.meshes.new("slivers")
    mesh.from_pydata([tuple(v) for v in vertices], [], triangles)
    mesh.attributes.new(decimate.LABEL, "INT", "FACE").data.foreach_set("value", labels)
    tidied = decimate._beautified(mesh)
    try:
        co, tris, label = decimate._arrays(tidied)
    finally:
        bpy.data.meshes.remove(tidied)
        bpy.data.meshes.remove(mesh)
    assert np.allclose(co, vertices)  # no vertex moves
    for k, (name, (_, piece_labels)) in enumerate(pieces.items()):
        mine = np.all((tris >= 4 * k) & (tris < 4 * k + 4), axis=1)
        assert mine.sum() == 2 and sorted(label[mine]) == sorted(piece_labels), name
        shared = set(tris[mine][0]) & set(tris[mine][1])
        long_diagonal = {4 * k, 4 * k + 1}
        assert (shared != long_diagonal) == (name == "sliver"), name
