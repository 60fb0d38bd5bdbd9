"""`bench --segmentation`: ownership against the rigs' own skin weights (DESIGN.md §1.4), on the
glTF rigs, plus Workbench pictures coloured by owner. Needs the bpy module."""

import os
import time

import numpy as np

from ..core import segmentation as seg
from ..core.mesh import triangulate_polygons

RIGS = ("RiggedSimple", "RiggedFigure", "CesiumMan", "Fox")


def weight_owner(weights, corners, starts, totals):
    """Per face, the bone with the largest summed skin weight over its corners (-1: none)."""
    face = np.repeat(np.arange(len(starts)), totals)
    summed = np.zeros((len(starts), weights.shape[1]))
    np.add.at(summed, face, weights[corners])
    owner = np.argmax(summed, axis=1)
    owner[summed.max(axis=1) <= 0] = -1
    return owner


def related(parents):
    """(B, B) bool: bone j is b itself, its parent, a child or a sibling."""
    count = len(parents)
    rel = np.eye(count, dtype=bool)
    for b, p in enumerate(parents):
        if p >= 0:
            rel[b, p] = rel[p, b] = True
            rel[b, parents == p] = True
    return rel


def scores(owner, reference, areas, parents):
    valid = reference >= 0
    a = areas[valid]
    agree = float((a * (owner[valid] == reference[valid])).sum() / a.sum())
    rel = related(parents)
    ok = (owner[valid] >= 0) & rel[reference[valid], np.maximum(owner[valid], 0)]
    gross = float((a * ~ok).sum() / a.sum())
    return agree, gross


def load_mesh(path, mesh=None):
    """Import a rig; the named skinned mesh (default: the one with the most vertex groups), other
    meshes removed. Returns (mesh object, armature object)."""
    import bpy

    from ..blender import commands

    if mesh is None:
        return commands.import_skinned(path)
    commands.load(path)
    arm = commands.find_armature()
    obj = bpy.data.objects[mesh]
    for other in [o for o in bpy.data.objects if o.type == "MESH" and o is not obj]:
        bpy.data.objects.remove(other)
    return obj, arm


def measure_rig(path, mesh=None, weights=True):
    """Segment a rig's mesh and score it against the argmax of its skin weights. `weights=False`
    removes the vertex groups first (read for the reference only): the no-weights case."""
    from ..blender import meshdata, raycast, scene_data

    obj, arm = load_mesh(path, mesh)
    m = scene_data.mesh_arrays(obj)
    names = scene_data.rig_arrays(obj, arm, points=m.vertices).names
    reference_weights = meshdata.vertex_group_weights(obj, names)
    if not weights:
        obj.vertex_groups.clear()
    r = scene_data.rig_arrays(obj, arm, points=m.vertices)
    corners, starts, totals = m.polygons
    tris, tri_face = triangulate_polygons(corners, starts, totals)
    t0 = time.perf_counter()
    owner, report = seg.segment(m.vertices, m.polygons, r.skeleton, active=r.active,
                                crossings=raycast.crossing_counter(m.vertices, tris))
    seconds = time.perf_counter() - t0
    orig_corners = meshdata.polygons(obj.data)[0]
    reference = weight_owner(reference_weights, orig_corners, starts, totals)
    _, areas = seg.face_centroids_and_areas(m.vertices, tris, tri_face, len(starts))
    agree, gross = scores(owner, reference, areas, r.skeleton.parents)
    adjacency = seg.face_adjacency(corners, starts, totals, len(starts))
    islands = seg.count_islands(owner, adjacency, len(r.names))
    stray = int(np.maximum(islands - 1, 0).sum())
    label = os.path.splitext(os.path.basename(path))[0] + (f" {mesh}" if mesh else "")
    return {"rig": os.path.basename(path), "label": label, "faces": len(starts),
            "bones": len(r.names), "names": r.names,
            "active": int(r.active.sum()), "agreement": agree, "gross": gross,
            "stray_islands": stray, "seconds": seconds, "report": report,
            "owner": owner, "reference": reference, "obj": obj.name,
            "skeleton": r.skeleton, "active_mask": r.active, "vertices": m.vertices,
            "polygons": m.polygons, "areas": areas}


def render_owners(row, path):
    """A Workbench picture of the rig's mesh coloured by owner."""
    import bpy

    from ..blender import ownership, render

    obj = bpy.data.objects[row["obj"]]
    for other in bpy.data.objects:
        other.hide_render = other.type != "MESH" or other is not obj
    for mod in obj.modifiers:  # show the rest pose
        mod.show_render = False
    ownership.store_owners(obj, row["owner"], row["names"])
    ownership.show_segments(obj)
    scene = bpy.context.scene
    render.workbench(scene, resolution=(520, 520), colour="VERTEX")
    fox = row["rig"] == "Fox.glb"
    render.frame_camera(scene, [obj], margin=1.1,
                        direction=(0.8, 1.0, -0.3) if fox else (-0.5, 1.0, -0.1))
    return render.render_still(scene, path)


def speed(faces=100_000, bones=60):
    """Seconds to segment a procedural tube of about `faces` faces along a chain of `bones`."""
    from ..blender import raycast
    from ..core import shapes

    v, t = shapes.tube_for_vertices(faces // 2, length=6.0)
    skeleton = shapes.chain_skeleton(bones, length=6.0)
    polygons = (t.ravel(), 3 * np.arange(len(t)), np.full(len(t), 3))
    t0 = time.perf_counter()
    seg.segment(v, polygons, skeleton, crossings=raycast.crossing_counter(v, t))
    return len(t), bones, time.perf_counter() - t0


def main(data_dir, out_dir=None, say=print):
    say("| rig | faces | bones (active) | agreement | gross errors | stray islands | by geodesic "
        "| seconds |")
    say("|---|---|---|---|---|---|---|---|")
    rows = []
    for name in RIGS:
        row = measure_rig(os.path.join(data_dir, f"{name}.glb"))
        rows.append(row)
        if out_dir and name in ("CesiumMan", "Fox"):
            os.makedirs(out_dir, exist_ok=True)
            row["picture"] = render_owners(row, os.path.join(out_dir, f"segments_{name}.png"))
        say(f"| {name} | {row['faces']} | {row['bones']} ({row['active']}) "
            f"| {row['agreement']:.3f} | {100 * row['gross']:.2f}% | {row['stray_islands']} "
            f"| {row['report'].by_geodesic} | {row['seconds']:.2f} |")
    for row in rows:
        if "picture" in row:
            say(f"picture: {row['picture']}")
    faces, bones, seconds = speed()
    say(f"speed: {faces} faces, {bones} bones segmented in {seconds:.2f} s")
    return rows
