"""Bone ownership on the mesh (DESIGN.md §1.4, §1.5): the FACE INT attribute `simplex_bone`
indexing the bone-name table `Object.simplex_deform.bones`, `simplex_locked` marking faces
assigned by hand and `simplex_owned` marking faces whose owner was assigned (a face added later
is not, and takes its neighbours' owner). Computing it: from the rig's weights, from geometry,
or both (Object.simplex_deform.ownership)."""

from dataclasses import dataclass

import numpy as np

from ..core import ownership as core_ownership
from ..core import segmentation as seg
from ..core.errors import BindError, BoneTableError
from ..core.mesh import triangulate_polygons
from . import inputs, mesh_io, raycast
from .inputs import LOCKED, OWNED, OWNER


@dataclass
class OwnershipReport:
    faces: int = 0
    by_weights: int = 0
    by_geometry: int = 0
    by_neighbours: int = 0  # unowned faces that took the owner around them
    by_whole_piece: int = 0  # pieces with no owner at all, given to their nearest bone
    locked: int = 0
    delta: float = 0.0  # the segmentation's δ, when it ran
    weights_only: bool = False  # Ownership: Weights, so geometry was not asked

    def summary(self):
        parts = [f"{self.by_weights} from weights", f"{self.by_geometry} from geometry"]
        if self.by_neighbours:
            parts.append(f"{self.by_neighbours} from their neighbours")
        if self.by_whole_piece:
            parts.append(f"{self.by_whole_piece} in unweighted pieces by the nearest bone")
            if self.weights_only and not self.by_weights:
                parts.append("no vertex is weighted to a deform bone, so each piece is rigid: "
                             "Ownership Auto or Geometry segments it")
        if self.locked:
            parts.append(f"{self.locked} locked")
        return ", ".join(parts)


def has_ownership(obj):
    attr = obj.data.attributes.get(OWNER)
    return (attr is not None and attr.domain == "FACE" and attr.data_type == "INT"
            and len(obj.simplex_deform.bones) > 0)


def owning_bones(obj):
    """The names of the bones that own faces of obj's stored ownership (empty without one)."""
    values = mesh_io.read_face_int(obj.data, OWNER)
    table = [b.name for b in obj.simplex_deform.bones]
    if values is None or not table:
        return set()
    used = np.unique(values[(values >= 0) & (values < len(table))])
    return {table[i] for i in used}


def remove_ownership(obj):
    """Remove what bind or segment stored (undone by unbind, or after a failed bind)."""
    for name in (OWNER, OWNED):
        mesh_io.remove_attribute(obj.data, name)
    obj.simplex_deform.bones.clear()
    obj.simplex_deform.owners_source = ""


def resolve(values, owned, table, bone_names):
    """Stored owners as indices into `bone_names` (-1: not assigned). Raises BoneTableError
    when a face's bone is not among them (renamed or deleted), naming the bone."""
    lookup = {name: i for i, name in enumerate(bone_names)}
    mapping = np.array([lookup.get(name, -2) for name in table] + [-1], dtype=np.int64)
    values = np.where((values >= 0) & (values < len(table)), values, len(table))
    owner = mapping[values]
    if owned is not None:
        owner[~owned] = -1
    missing = np.unique(values[owner == -2])
    if len(missing):
        names = ", ".join(f"'{table[i]}'" for i in missing[:5])
        count = int(np.count_nonzero(owner == -2))
        raise BoneTableError(
            f"{count} faces are owned by {names}, which the armature's deform bones no longer "
            "include (deleted, or renamed and moved: a bone only renamed is followed): run "
            "Segment again to give its faces other bones, or undo the change"
        )
    return owner


def store(obj, owner, bone_names, rig=None):
    """Write owners (indices into bone_names), mark them assigned, make bone_names the table
    (with each bone's rest head and tail from `rig`, so a renamed bone is found again)."""
    table = obj.simplex_deform.bones
    table.clear()
    joints = _joints(rig, bone_names)
    for name, rest in zip(bone_names, joints, strict=True):
        item = table.add()
        item.name = name
        item.rest = rest
    mesh_io.write_face_int(obj.data, OWNER, owner)
    mesh_io.write_face_bool(obj.data, OWNED, owner >= 0)


def _joints(rig, names):
    """(len(names), 6) each bone's rest head and tail in armature space (zeros: unknown)."""
    out = np.zeros((len(names), 6))
    if rig is not None:
        index = {n: i for i, n in enumerate(rig.names)}
        for k, name in enumerate(names):
            if name in index:
                out[k] = np.concatenate([rig.heads[index[name]], rig.tails[index[name]]])
    return out


def follow_renames(obj, rig):
    """Rename the entries of obj's bone table whose bone was renamed in `rig` (found by its
    rest head and tail, ownership.renamed_bones: Blender renames the vertex groups with the
    bone, the owners follow too). Returns [(old, new)]."""
    table = obj.simplex_deform.bones
    if rig is None or not len(table):
        return []
    joints = _joints(rig, rig.names)
    extent = float(np.ptp(joints.reshape(-1, 3), axis=0).max()) if len(joints) else 0.0
    renamed = core_ownership.renamed_bones(
        [b.name for b in table], np.array([tuple(b.rest) for b in table]), rig.names, joints,
        1e-6 * max(extent, 1e-9))
    index = {n: i for i, n in enumerate(rig.names)}
    for item in table:
        if item.name in renamed:
            item.name = renamed[item.name]
        if not any(item.rest) and item.name in index:  # a file from before they were kept
            item.rest = joints[index[item.name]]
    return sorted(renamed.items())


def compute(obj, armature, source="AUTO", delta=0.0, progress=None, mesh=None, rig=None,
            keep=None, mesh_rig=None):
    """Owner per face (indices into the rig's deform bones), every face owned. `keep` (faces,)
    owners to keep (-1: compute), e.g. faces assigned by hand; mesh / rig / mesh_rig what the
    caller already read. Returns (owner, names, report)."""
    say = progress or (lambda fraction, text: None)
    mesh = mesh or inputs.read_mesh(obj)
    rig = rig or inputs.read_rig(armature)
    if not rig.names:
        raise BindError(f"armature '{armature.name}' has no deform bones (enable Deform on the "
                        "bones that should move the mesh)")
    corners, starts, totals = mesh.polygons
    n_faces = len(starts)
    report = OwnershipReport(faces=n_faces, weights_only=source == "WEIGHTS")
    owner = np.full(n_faces, -1, dtype=np.int64) if keep is None else keep.copy()
    report.locked = int((owner >= 0).sum())
    weights = None  # read once, for the owners and the rig's weight hint
    if source in ("AUTO", "WEIGHTS"):
        weights = mesh_io.vertex_group_weights(obj, rig.names)
        from_weights = core_ownership.owners_from_weights(weights, mesh.corners, starts, totals)
        take = (owner < 0) & (from_weights >= 0)
        owner[take] = from_weights[take]
        report.by_weights = int(take.sum())
    mesh_rig = mesh_rig or inputs.mesh_rig(obj, armature, mesh.vertices, rig, weights=weights)
    skeleton, active = mesh_rig.skeleton, mesh_rig.active
    vertices = mesh_rig.points(mesh.vertices)  # where the skeleton is: the solve's space
    tris, tri_face = triangulate_polygons(corners, starts, totals)
    if source in ("AUTO", "GEOMETRY") and (owner < 0).any():
        say(0.2, "segmenting")
        fixed = owner >= 0
        geometric, seg_report = seg.segment(
            vertices, mesh.polygons, skeleton, active=active,
            crossings=raycast.crossing_counter(vertices, tris),
            delta=delta if delta > 0 else None, locked=fixed, locked_owner=owner,
            progress=lambda f, text: say(0.2 + 0.7 * f, text),
        )
        report.by_geometry = int((~fixed).sum())
        report.delta = seg_report.delta
        owner = geometric
    if (owner < 0).any():
        centroids, areas = seg.face_centroids_and_areas(vertices, tris, tri_face, n_faces)
        piece, _ = seg.face_pieces(vertices, tris, tri_face, n_faces)
        owner, report.by_neighbours, report.by_whole_piece = core_ownership.complete(
            owner, seg.face_adjacency(corners, starts, totals, n_faces), piece, centroids,
            areas, skeleton, active)
    say(1.0, "owned")
    return owner, rig.names, report


def assign(obj, armature, source="AUTO", delta=0.0, progress=None, keep_locked=True,
           mesh=None, rig=None, mesh_rig=None):
    """Compute and store the ownership (faces assigned by hand keep their bone); mesh / rig /
    mesh_rig what the caller already read."""
    mesh = mesh or inputs.read_mesh(obj)
    rig = rig or inputs.read_rig(armature)
    keep = None
    follow_renames(obj, rig)
    if keep_locked:
        locked = mesh_io.read_face_bool(obj.data, LOCKED)
        values = mesh_io.read_face_int(obj.data, OWNER)
        if locked is not None and locked.any() and values is not None:
            previous = resolve(values, None, [b.name for b in obj.simplex_deform.bones],
                               rig.names)
            keep = np.where(locked, previous, -1)
    owner, names, report = compute(obj, armature, source, delta, progress, mesh, rig, keep,
                                   mesh_rig)
    store(obj, owner, names, rig)
    obj.simplex_deform.owners_source = source
    return report


def complete_stored(obj, bind_inputs, bone_names):
    """The stored owners for a bind, with faces added since (not assigned) given the owner
    around them and stored. Returns (owner, number of faces that were completed)."""
    i = bind_inputs
    owner = resolve(i.owner_values, i.owned, i.bone_table, bone_names)
    missing = owner < 0
    if not missing.any():
        return owner, 0
    corners, starts, totals = i.mesh.polygons
    adjacency = seg.face_adjacency(corners, starts, totals, len(starts))
    owner = core_ownership.spread_to_unowned(owner, adjacency)
    if (owner < 0).any():
        return None, int(missing.sum())  # a whole piece without owner: compute again
    store(obj, owner, bone_names, i.rig)
    return owner, int(missing.sum())


def assign_selected_faces(obj, bone_name, bm):
    """Edit mode: the selected faces of bmesh `bm` go to `bone_name` and are locked.
    Returns the number of faces assigned."""
    names = [b.name for b in obj.simplex_deform.bones]
    if bone_name not in names:
        names.append(bone_name)
        obj.simplex_deform.bones.add().name = bone_name
    index = names.index(bone_name)
    layer = bm.faces.layers.int.get(OWNER) or bm.faces.layers.int.new(OWNER)
    # Blender 4.2's bmesh has no bool layers: there these flags are INT layers (mesh_io).
    kind = bm.faces.layers.bool if hasattr(bm.faces.layers, "bool") else bm.faces.layers.int
    lock = kind.get(LOCKED) or kind.new(LOCKED)
    owned = kind.get(OWNED) or kind.new(OWNED)
    count = 0
    for face in bm.faces:
        if face.select:
            face[layer] = index
            face[lock] = True
            face[owned] = True
            count += 1
    return count


def segment_colours(count):
    """One distinct RGBA colour per bone (golden-ratio hues)."""
    hue = (np.arange(count) * 0.618033988749895) % 1.0
    k = (np.array([5.0, 3.0, 1.0])[None, :] + hue[:, None] * 6.0) % 6.0
    rgb = 0.85 - 0.6 * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return np.concatenate([rgb, np.ones((count, 1))], axis=1)


SEGMENT_COLOURS = "simplex_segments"


def show_segments(obj):
    """A CORNER colour attribute, one colour per owning bone (grey: no owner); made active so
    Solid view with Attribute colouring shows it. Returns the number of bones shown."""
    mesh = obj.data
    values = mesh_io.read_face_int(mesh, OWNER)
    if values is None:
        raise BindError("the mesh has no segmentation yet: run Segment first")
    table = [b.name for b in obj.simplex_deform.bones]
    palette = np.vstack([segment_colours(max(len(table), 1)), [0.5, 0.5, 0.5, 1.0]])
    values = np.where((values >= 0) & (values < len(table)), values, len(palette) - 1)
    totals = np.empty(len(mesh.polygons), dtype=np.int64)
    mesh.polygons.foreach_get("loop_total", totals)
    corner_colour = palette[np.repeat(values, totals)]
    hide_segments(obj)
    attr = mesh.color_attributes.new(SEGMENT_COLOURS, "BYTE_COLOR", "CORNER")
    attr.data.foreach_set("color", corner_colour.astype(np.float32).ravel())
    mesh.color_attributes.active_color = attr
    return len(table)


def hide_segments(obj):
    attr = obj.data.color_attributes.get(SEGMENT_COLOURS)
    if attr is not None:
        obj.data.color_attributes.remove(attr)
        return True
    return False
