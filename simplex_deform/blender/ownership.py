"""Bone ownership on the mesh (DESIGN.md §1.4): the FACE INT attribute `simplex_bone` indexing
the bone-name table `Object.simplex_deform.bones`, the FACE BOOLEAN `simplex_locked` marking
faces assigned by hand, and running segmentation."""

import numpy as np

from ..core import segmentation as seg
from ..core.errors import SimplexDeformError
from ..core.mesh import triangulate_polygons
from . import meshdata, raycast, scene_data

OWNER = "simplex_bone"
LOCKED = "simplex_locked"


class BoneTableError(SimplexDeformError):
    """The stored ownership names a bone the armature no longer has."""


def bone_table(obj):
    return [item.name for item in obj.simplex_deform.bones]


def set_bone_table(obj, names):
    table = obj.simplex_deform.bones
    table.clear()
    for name in names:
        table.add().name = name


def read_locked(mesh):
    attr = mesh.attributes.get(LOCKED)
    out = np.zeros(len(mesh.polygons), dtype=bool)
    if attr is not None and attr.domain == "FACE" and attr.data_type == "BOOLEAN":
        attr.data.foreach_get("value", out)
    return out


def has_ownership(obj):
    attr = obj.data.attributes.get(OWNER)
    return (attr is not None and attr.domain == "FACE" and attr.data_type == "INT"
            and len(obj.simplex_deform.bones) > 0)


def remove_ownership(obj):
    """Remove what segmentation stored (after a bind that segmented is undone by unbind or
    fails)."""
    attr = obj.data.attributes.get(OWNER)
    if attr is not None:
        obj.data.attributes.remove(attr)
    obj.simplex_deform.bones.clear()


def owners_for(obj, bone_names):
    """Each face's owner as an index into `bone_names` (-1 = none). Raises BoneTableError when a
    face's bone is not among them (renamed or deleted), naming the bone."""
    values = meshdata.read_face_int(obj.data, OWNER)
    table = bone_table(obj)
    if values is None or not table:
        return None
    lookup = {name: i for i, name in enumerate(bone_names)}
    mapping = np.array([lookup.get(name, -2) for name in table] + [-1], dtype=np.int64)
    values = np.where((values >= 0) & (values < len(table)), values, len(table))
    owner = mapping[values]
    missing = np.unique(values[owner == -2])
    if len(missing):
        names = ", ".join(f"'{table[i]}'" for i in missing[:5])
        count = int(np.count_nonzero(owner == -2))
        raise BoneTableError(
            f"{count} faces are owned by {names}, which the armature's deform bones no longer "
            "include (renamed or deleted?): rename it back, or run Segment again"
        )
    return owner


def store_owners(obj, owner, bone_names):
    """Write owners (indices into bone_names) and make bone_names the table."""
    set_bone_table(obj, bone_names)
    meshdata.write_face_int(obj.data, OWNER, owner)


def segment_object(obj, armature, delta=0.0, keep_locked=True, progress=None, arrays=None,
                   rig=None):
    """Run segmentation on a mesh object and store it; returns the SegmentationReport.
    `arrays` / `rig` (scene_data) may be passed when the caller already read them."""
    arrays = arrays or scene_data.mesh_arrays(obj)
    rig = rig or scene_data.rig_arrays(obj, armature, points=arrays.vertices)
    if not rig.names:
        raise SimplexDeformError(f"armature '{armature.name}' has no deform bones")
    locked = read_locked(obj.data) if keep_locked else np.zeros(len(obj.data.polygons), bool)
    locked_owner = None
    if locked.any():
        previous = owners_for(obj, rig.names)
        if previous is None:
            locked[:] = False
        else:
            locked_owner = previous
            locked &= previous >= 0
    corners, starts, totals = arrays.polygons
    tris, _ = triangulate_polygons(corners, starts, totals)
    owner, report = seg.segment(
        arrays.vertices, arrays.polygons, rig.skeleton, active=rig.active,
        crossings=raycast.crossing_counter(arrays.vertices, tris),
        delta=delta if delta > 0 else None, locked=locked, locked_owner=locked_owner,
        progress=progress,
    )
    store_owners(obj, owner, rig.names)
    return report


def assign_selected_faces(obj, bone_name, bm):
    """Edit mode: the selected faces of bmesh `bm` go to `bone_name` and are locked.
    Returns the number of faces assigned."""
    names = bone_table(obj)
    if bone_name not in names:
        names.append(bone_name)
        obj.simplex_deform.bones.add().name = bone_name
    index = names.index(bone_name)
    layer = bm.faces.layers.int.get(OWNER) or bm.faces.layers.int.new(OWNER)
    lock = bm.faces.layers.bool.get(LOCKED) or bm.faces.layers.bool.new(LOCKED)
    count = 0
    for face in bm.faces:
        if face.select:
            face[layer] = index
            face[lock] = True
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
    values = meshdata.read_face_int(mesh, OWNER)
    if values is None:
        raise SimplexDeformError("the mesh has no segmentation yet: run Segment first")
    table = bone_table(obj)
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
