"""`bench --segmentation`: ownership against the rigs' own skin weights (DESIGN.md §1.4), on the
glTF rigs, plus Workbench pictures coloured by owner. Needs the bpy module."""

import os
import time

import numpy as np

from ..core import segmentation as seg
from ..core.mesh import triangulate_polygons
from ..core.ownership import face_weights, owners_from_face_weights

RIGS = (("RiggedSimple", None), ("RiggedFigure", None), ("CesiumMan", None), ("Fox", None),
        ("RobotExpressive", "Hand.L"), ("RobotExpressive", "Hand.R"))
PICTURES = ("CesiumMan", "Fox", "RobotExpressive Hand.L", "RobotExpressive Hand.R")


# Two bones' summed weights within this fraction of the larger tie: the artist's weights do not
# decide the face, and either bone is scored right (np.argmax would pick the lower index).
TIE = 1e-3


def weight_owner(weights, corners, starts, totals, tie=TIE):
    """Per face, the bone with the largest summed skin weight over its corners (-1: none), and
    (F, B) bool: the bones tied with it (within `tie` of the largest, itself included)."""
    summed = face_weights(weights, corners, starts, totals)
    best = summed.max(axis=1)
    owner = owners_from_face_weights(summed)
    tied = (summed >= (1.0 - tie) * best[:, None]) & (best[:, None] > 0)
    return owner, tied


def related(parents):
    """(B, B) bool: bone j is b itself, its parent, a child or a sibling."""
    count = len(parents)
    rel = np.eye(count, dtype=bool)
    for b, p in enumerate(parents):
        if p >= 0:
            rel[b, p] = rel[p, b] = True
            rel[b, parents == p] = True
    return rel


def scores(owner, reference, areas, parents, accepted=None):
    """Agreement and gross error by area against `reference` (-1: not scored). accepted (F, B)
    bool: the bones each face admits as its reference (default: the reference alone)."""
    valid = reference >= 0
    if accepted is None:
        accepted = np.zeros((len(reference), len(parents)), bool)
        accepted[np.nonzero(valid)[0], reference[valid]] = True
    a = areas[valid]
    own = np.maximum(owner[valid], 0)
    known = owner[valid] >= 0
    agree = float((a * (known & accepted[valid, own])).sum() / a.sum())
    near = (accepted[valid].astype(np.int32) @ related(parents).astype(np.int32)) > 0
    ok = known & near[np.arange(len(own)), own]
    gross = float((a * ~ok).sum() / a.sum())
    return agree, gross


def measure_rig(path, mesh=None, weights=True):
    """Segment a rig's mesh and score it against the argmax of its skin weights. `weights=False`
    removes the vertex groups first (read for the reference only): the no-weights case."""
    from ..blender import commands, inputs, mesh_io, raycast

    obj, arm = commands.import_skinned(path, mesh)
    m = inputs.read_mesh(obj)
    names = inputs.read_rig(arm).names
    reference_weights = mesh_io.vertex_group_weights(obj, names)
    if not weights:
        obj.vertex_groups.clear()
    r = inputs.mesh_rig(obj, arm, m.vertices)
    vertices = r.points(m.vertices)  # where the skeleton is (as ownership.compute)
    corners, starts, totals = m.polygons
    tris, tri_face = triangulate_polygons(corners, starts, totals)
    t0 = time.perf_counter()
    owner, report = seg.segment(vertices, m.polygons, r.skeleton, active=r.active,
                                crossings=raycast.crossing_counter(vertices, tris))
    seconds = time.perf_counter() - t0
    orig_corners = mesh_io.polygons(obj.data)[0]
    reference, tied = weight_owner(reference_weights, orig_corners, starts, totals)
    _, areas = seg.face_centroids_and_areas(vertices, tris, tri_face, len(starts))
    agree, gross = scores(owner, reference, areas, r.skeleton.parents, tied)
    strict = scores(owner, reference, areas, r.skeleton.parents)
    adjacency = seg.face_adjacency(corners, starts, totals, len(starts))
    islands = seg.count_islands(owner, adjacency, len(r.names))
    stray = int(np.maximum(islands - 1, 0).sum())
    label = os.path.splitext(os.path.basename(path))[0] + (f" {mesh}" if mesh else "")
    return {"rig": os.path.basename(path), "label": label, "faces": len(starts),
            "bones": len(r.names), "names": r.names,
            "active": int(r.active.sum()), "agreement": agree, "gross": gross,
            "strict": strict, "tied": tied,
            "stray_islands": stray, "seconds": seconds, "report": report,
            "owner": owner, "reference": reference, "obj": obj.name,
            "skeleton": r.skeleton, "active_mask": r.active, "vertices": vertices,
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
    ownership.store(obj, row["owner"], row["names"])
    ownership.show_segments(obj)
    scene = bpy.context.scene
    render.workbench(scene, resolution=(520, 520), colour="VERTEX")
    fox = row["rig"] == "Fox.glb"
    hand = "Hand" in row.get("label", "")
    direction = (0.8, 1.0, -0.3) if fox else (0.0, 1.0, 0.25) if hand else (-0.5, 1.0, -0.1)
    render.frame_camera(scene, [obj], margin=1.1, direction=direction)
    return render.render_still(scene, path)


def _tube_between(a, b, radius, rings=6, sides=10, squash=1.0):
    """A closed tube from point a to point b (its cross-section squashed along one side)."""
    from ..core import shapes
    from ..core.rotations import minimal_rotation

    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    v, t = shapes.tube(rings=rings, sides=sides, radius=radius, length=length)
    v = v * [1.0, squash, 1.0]
    rot = minimal_rotation(np.array([[0.0, 0.0, 1.0]]), ((b - a) / length)[None])[0]
    return v @ rot.T + a, t


def _assemble(parts):
    """Concatenate (vertices, triangles, bone) parts: (vertices, triangles, owner per face)."""
    vertices, triangles, owner, offset = [], [], [], 0
    for v, t, bone in parts:
        vertices.append(v)
        triangles.append(t + offset)
        owner.append(np.full(len(t), bone))
        offset += len(v)
    return np.concatenate(vertices), np.concatenate(triangles), np.concatenate(owner)


def procedural_hand(radius=0.1, sink=0.5):
    """A palm and five fingers of three separate pieces each (a Mixamo-style hand): fingers
    side by side and touching, every piece overlapping the next one past the knuckle, the bones
    sunk toward the palm side by `sink` of the finger radius (where a rig's joints sit). Returns
    (vertices, triangles, Skeleton, owner per face: the bone each piece belongs to)."""
    from ..core.skeleton import Skeleton

    heads, tails, parents = [[0.0, 0, 0]], [[1.0, 0, 0]], [-1]
    parts = [(*_tube_between([-0.05, 0, 0], [1.05, 0, 0], 0.45, rings=8, sides=16,
                             squash=0.3), 0)]
    bases = [([1.0, y, 0.0], [1.0, 0.0, 0.0]) for y in (-0.3, -0.1, 0.1, 0.3)]
    bases.insert(0, ([0.35, -0.42, 0.0], [0.6, -0.8, 0.0]))  # the thumb
    for base, direction in bases:
        d = np.asarray(direction) / np.linalg.norm(direction)
        joint = np.asarray(base)
        parent = 0
        for length in (0.3, 0.25, 0.22):
            bone = len(heads)
            heads.append(joint + [0.0, 0.0, -sink * radius])
            tails.append(joint + length * d + [0.0, 0.0, -sink * radius])
            parents.append(parent)
            parts.append((*_tube_between(joint - 0.03 * d, joint + 1.3 * length * d, radius),
                          bone))
            joint, parent = joint + length * d, bone
    v, t, owner = _assemble(parts)
    return v, t, Skeleton(heads, tails, parents), owner


def procedural_animal(front_legs=False):
    """A quadruped: body, a fat head with an ear, four legs (separate pieces); the left hind
    foot is a leaf whose end (an importer's guessed tail, poking out of the paw) points forward
    at the head, across the whole body. The front of the head lies beyond the head bone's end
    (it has a child, the ear) and outside every domain but the foot's open one. Returns
    (vertices, triangles, Skeleton, owner per face by construction, foot bone)."""
    from ..core.skeleton import Skeleton

    heads = [[0.2, 0, 0], [2.0, 0, 0], [3.8, 0, 0], [4.4, 0, 0]]
    tails = [[2.0, 0, 0], [3.8, 0, 0], [4.4, 0, 0], [4.4, 0, 1.0]]
    parents = [-1, 0, 1, 2]
    body_v, body_t = _tube_between([0, 0, 0], [3.95, 0, 0], 0.5, rings=24, sides=16)
    centre = body_v[body_t].mean(axis=1)[:, 0]
    parts = [(body_v, body_t, 0),
             (*_tube_between([3.85, 0, 0], [5.3, 0, 0], 0.65, rings=10, sides=16), 2),
             (*_tube_between([4.4, 0, 0.5], [4.4, 0, 1.1], 0.12, rings=5), 3)]
    legs = ((0.4, 0.3, 0), (0.4, -0.3, 0), (3.6, 0.3, 1), (3.6, -0.3, 1))
    for x, y, spine in legs[:4 if front_legs else 2]:
        hip, knee, ankle = [x, y, -0.1], [x, y, -0.9], [x, y, -1.5]
        thigh, shin = len(heads), len(heads) + 1
        heads += [hip, knee]
        tails += [knee, ankle]
        parents += [spine, thigh]
        parts.append((*_tube_between([x, y, -0.2], [x, y, -0.9], 0.15, rings=8), thigh))
        parts.append((*_tube_between([x, y, -0.9], [x, y, -1.6], 0.15, rings=8), shin))
        if x < 1 and y > 0:  # the leaf: its end points at the head, 4 units away
            foot = len(heads)
            aim = np.array([4.6, 0.0, 0.0]) - ankle
            toe = np.asarray(ankle) + 0.3 * aim / np.linalg.norm(aim)
            heads.append(ankle)
            tails.append(toe)
            parents.append(shin)
            paw = np.asarray(ankle) + 0.15 * aim / np.linalg.norm(aim)
            parts.append((*_tube_between(np.asarray(ankle) - 0.05 * aim / np.linalg.norm(aim),
                                         paw, 0.12, rings=5), foot))
    v, t, owner = _assemble(parts)
    owner[:len(body_t)] = np.where(centre < 2.0, 0, 1)  # the body: one piece, two bones
    return v, t, Skeleton(heads, tails, parents), owner, foot


def measure_procedural(name, crossings_for=None):
    """Segment a procedural mesh (no weights) and score it against its owners by
    construction. crossings_for(vertices, triangles) -> crossings (default: the ray caster)."""
    if crossings_for is None:
        from ..blender import raycast

        crossings_for = raycast.crossing_counter
    made = procedural_hand() if name == "hand" else procedural_animal()
    v, t, skeleton, reference = made[:4]
    polygons = (t.ravel(), 3 * np.arange(len(t)), np.full(len(t), 3))
    t0 = time.perf_counter()
    owner, report = seg.segment(v, polygons, skeleton, crossings=crossings_for(v, t))
    seconds = time.perf_counter() - t0
    _, areas = seg.face_centroids_and_areas(v, t, np.arange(len(t)), len(t))
    agree, gross = scores(owner, reference, areas, skeleton.parents)
    adjacency = seg.face_adjacency(*polygons, len(t))
    pieces, _ = seg.face_pieces(v, t, np.arange(len(t)), len(t))
    stray = int(np.maximum(seg.count_islands(owner, adjacency, skeleton.count, pieces) - 1,
                           0).sum())
    return {"rig": name, "label": f"procedural {name}", "faces": len(t),
            "bones": skeleton.count, "active": skeleton.count, "agreement": agree,
            "gross": gross, "stray_islands": stray, "seconds": seconds, "report": report,
            "owner": owner, "reference": reference, "pieces": pieces, "skeleton": skeleton,
            "extra": made[4:]}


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
    say("| mesh | faces | bones | weights hint: agreement / gross / stray | no weights: "
        "agreement / gross / stray | no weights, bare argmax: agreement / gross "
        "| automatic δ | outside bones | whole pieces | seconds |")
    say("|---|---|---|---|---|---|---|---|---|---|")
    rows = []

    def line(label, row, hinted):
        rep = row["report"]
        hint = (f"{hinted['agreement']:.3f} / {100 * hinted['gross']:.2f}% / "
                f"{hinted['stray_islands']}") if hinted else "—"
        strict = (f"{row['strict'][0]:.4f} / {100 * row['strict'][1]:.2f}%"
                  if "strict" in row else "—")
        say(f"| {label} | {row['faces']} | {row['bones']} ({row['active']}) | {hint} "
            f"| {row['agreement']:.3f} / {100 * row['gross']:.2f}% / {row['stray_islands']} "
            f"| {strict} "
            f"| {rep.delta:.4g} | {rep.outside_bones} | {rep.whole_pieces} of {rep.pieces} "
            f"| {row['seconds']:.2f} |")

    for name, mesh in RIGS:
        path = os.path.join(data_dir, f"{name}.glb")
        hinted = measure_rig(path, mesh=mesh, weights=True)
        row = measure_rig(path, mesh=mesh, weights=False)
        row["hinted"] = hinted
        rows.append(row)
        if out_dir and row["label"] in PICTURES:
            os.makedirs(out_dir, exist_ok=True)
            slug = row["label"].replace(" ", "_")
            row["picture"] = render_owners(row, os.path.join(out_dir, f"segments_{slug}.png"))
        line(row["label"], row, hinted)
    for name in ("hand", "animal"):
        row = measure_procedural(name)
        rows.append(row)
        line(row["label"], row, None)
    for row in rows:
        if "picture" in row:
            say(f"picture (no weights): {row['picture']}")
    faces, bones, seconds = speed()
    say(f"speed: {faces} faces, {bones} bones segmented in {seconds:.2f} s")
    return rows
