"""What the extension does, as plain functions with their rollback (DESIGN.md §2): bind,
unbind, solve a frame, segment. Operators, handlers and the command line all call these; none
goes through `bpy.ops` to reach another.

A bind is one read (inputs.read_bind_inputs), one core call (core.deformer.bind), one store
(registry). A frame is, per armature, one pose read, one core call per mesh
(core.binding.MeshBinding.deform) and one write per mesh.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from ..core import ownership as core_ownership
from ..core.binding import CarriedKeys, MeshBinding, deform_all, vertex_bones
from ..core.errors import BindError, SimplexDeformError
from ..core.mesh import is_planar_xy
from ..core.proxy import bind_decimated
from . import inputs, mesh_io, output, ownership, registry
from .decimate import decimate


def check_bindable(obj):
    if obj is None or obj.type != "MESH":
        raise BindError("select a mesh object to bind")
    if obj.mode == "EDIT":
        raise BindError(f"'{obj.name}' is in Edit Mode: leave Edit Mode to bind (a file "
                        "saved in Edit Mode opens in it: switch to Object Mode and save it)")
    if len(obj.data.polygons) == 0:
        raise BindError(f"'{obj.name}' has no faces to deform")
    linked = library_part(obj)
    local = "Object > Relations > Make Local > Selected Objects and Data"
    if linked and obj.simplex_deform.is_bound:
        raise BindError(f"'{obj.name}': {linked}: it plays its rig's own Armature modifier here "
                        "(Simplex Deform writes the posed positions on its mesh, which cannot "
                        f"be changed here). Make the object and its mesh local ({local}) to "
                        "play Simplex Deform's")
    if linked:
        raise BindError(f"'{obj.name}': {linked}, and bind stores the faces' owners and the "
                        "posed positions on the object and its mesh, which cannot be changed "
                        f"here. Make them local ({local}), or bind in the library's own file")
    arm = obj.simplex_deform.armature
    if arm is None and obj.parent is not None and obj.parent.type == "ARMATURE":
        arm = obj.parent  # a part parented to a bone, before an armature is chosen
    why = moves_with_rig(obj, arm) if arm is not None else None
    if why:
        raise BindError(f"'{obj.name}' is {why}: there is nothing to bind (binding it would "
                        "move it twice)")
    other = other_rig_modifier(obj, arm)
    if other is not None:
        raise BindError(f"'{obj.name}' is deformed by armature '{other.object.name}' (its "
                        f"Armature modifier '{other.name}'), not by '{arm.name}': choose "
                        f"'{other.object.name}' as its armature, or remove that modifier "
                        "(it would move the mesh a second time)")
    sharing = bound_sharing_mesh(obj)
    if sharing is not None:
        raise BindError(
            f"'{obj.name}' shares its mesh data '{obj.data.name}' with '{sharing.name}', which "
            "is bound: a bound mesh keeps its posed positions on its mesh data, so one would "
            "show the other's. Give it its own (Object > Relations > Make Single User > Object "
            "& Data) and bind again")
    copies = copies_before_rig(obj, arm) if arm is not None else None
    if copies is not None:
        kind = COPYING_MODIFIERS[copies.type]
        raise BindError(
            f"'{obj.name}' has {kind} modifier '{copies.name}' before its Armature modifier: "
            "Blender deforms the copies it makes by their own bones, but Simplex Deform moves "
            "the mesh's own vertices, and the copies would repeat their pose. Apply "
            f"'{copies.name}' to bind every copy, or move it below the Armature modifier")


def bound_sharing_mesh(obj):
    """Another bound object using obj's mesh data (a linked duplicate), or None."""
    import bpy

    return next((o for o in bpy.data.objects if o != obj and o.data == obj.data and
                 o.type == "MESH" and o.simplex_deform.is_bound), None)


# Modifiers that copy the mesh: above the rig's Armature modifier each copy follows its own
# bones (a mirrored half its side's); above the output modifier it would repeat the mesh's pose.
COPYING_MODIFIERS = {"MIRROR": "a Mirror", "ARRAY": "an Array"}


def copies_before_rig(obj, armature):
    """The first enabled modifier that copies the mesh above obj's Armature modifier of
    `armature`, or None."""
    for mod in obj.modifiers:
        if mod.type == "ARMATURE" and mod.object == armature:
            return None
        if mod.type in COPYING_MODIFIERS and (mod.show_viewport or mod.show_render):
            return mod
    return None


def library_part(obj):
    """Why obj or its mesh comes from a library (linked, or a library override), else None."""
    for what, block in (("the object", obj), (f"its mesh '{obj.data.name}'", obj.data)):
        if block.library is not None:
            return f"{what} is linked from '{block.library.filepath}'"
        if block.override_library is not None:
            return f"{what} is a library override"
    return None


DISPLAY_SHAPE = "a bone display shape"  # why such a mesh is left alone (left_out_lines)


def other_rig_modifier(obj, armature):
    """An enabled Armature modifier of obj naming another armature, when none names
    `armature` (binding obj to `armature` would leave it on: the mesh moved twice), else
    None."""
    if armature is None or deformed_by(obj, armature):
        return None
    return next((m for m in obj.modifiers if m.type == "ARMATURE" and m.object is not None
                 and m.object != armature and (m.show_viewport or m.show_render)), None)


def deformed_by(obj, armature):
    """Whether one of obj's Armature modifiers names `armature`."""
    return any(m.type == "ARMATURE" and m.object == armature for m in obj.modifiers)


def moves_with_rig(obj, armature, shapes=None):
    """Why a mesh that no Armature modifier of `armature` deforms already moves with it (or is
    not part of the character), else None. shapes: custom_shapes(armature), when known."""
    if deformed_by(obj, armature):
        return None
    if obj.name_full in (custom_shapes(armature) if shapes is None else shapes):
        return DISPLAY_SHAPE
    if obj.parent == armature and obj.parent_type == "BONE":
        return f"parented to bone '{obj.parent_bone}': it already moves rigidly with it"
    return None


@dataclass
class BindSummary:
    name: str
    faces: int = 0
    bones: int = 0
    seconds: float = 0.0
    path: str = ""
    pieces: int = 0
    rigid_pieces: int = 0
    ownership: str = ""  # how faces got their owner, when bind assigned it
    unused_bones: list = field(default_factory=list)  # names
    rig_exact: bool = False  # Blender's Armature modifier gives exactly this result
    solve_vertices: int = 0  # the decimated copy's vertices (0: every vertex is solved)
    vertices: int = 0  # the mesh's own, seams merged
    unread: list = field(default_factory=list)  # the rig's modifier settings bind does not read
    renamed: list = field(default_factory=list)  # (old, new) bone names the owners followed
    owning: int = 0  # bones that own faces (0: not counted)

    def line(self):
        pieces = "1 piece" if self.pieces == 1 else f"{self.pieces} pieces"
        bones = "1 bone" if self.bones == 1 else f"{self.bones} bones"
        if 0 < self.owning < self.bones:
            bones += f" ({self.owning} owning faces)"
        text = (f"bound '{self.name}': {self.faces} faces, {bones}, "
                f"{pieces} ({self.rigid_pieces} rigid), {self.seconds:.2f} s")
        if self.solve_vertices:
            text += (f"; solved on a copy of {self.solve_vertices} of its {self.vertices} "
                     "vertices (Solve Vertices)")
        if self.ownership:
            text += f"; owners: {self.ownership}"
        for old, new in self.renamed:
            text += f"; bone '{old}' is now '{new}': its faces follow it"
        if self.rig_exact:
            text += ("; every piece moves with one bone and weighs on it alone: Blender's "
                     "Armature modifier gives exactly this, so it stays on")
        for note in self.unread:
            text += f"; {note}"
        if self.unused_bones:
            text += f"; {unused_bones_text(self.unused_bones)}"
        return text


def unused_bones_text(names):
    """The note on bones weighted on a mesh that own none of its faces."""
    return ("bones weighted here but owning no face (their weights have no effect): "
            + _listed(names, 8, quote=""))


def unread_modifier_settings(obj, armature):
    """What obj's Armature modifiers of `armature` do that bind does not read, one line each:
    a vertex group limiting the armature to part of the mesh, bone envelopes instead of vertex
    groups (Blender's own result there differs from the bound one)."""
    notes = []
    for mod in obj.modifiers:
        if mod.type != "ARMATURE" or mod.object != armature:
            continue
        if mod.vertex_group:
            notes.append(f"its Armature modifier '{mod.name}' limits the armature to vertex "
                         f"group '{mod.vertex_group}'"
                         + (" (inverted)" if mod.invert_vertex_group else "")
                         + ", which bind does not read: the whole mesh follows its bones")
        if mod.use_bone_envelopes:
            notes.append(f"its Armature modifier '{mod.name}' uses bone envelopes, which "
                         "bind does not read: faces follow their owners (vertex groups, else "
                         "the mesh's shape)")
    return notes


def bind_object(obj, progress=None, record_rest=False):
    """Bind one mesh (assigning ownership first when it has none); returns a BindSummary.
    record_rest: take the hook objects' current placement as their rest (an explicit bind)."""
    say = progress or (lambda fraction, text: None)
    t0 = time.perf_counter()
    check_bindable(obj)
    s = obj.simplex_deform
    if adopt_modifier_armature(obj):
        s.bind_adopted_armature = True
    arm = s.armature
    summary = BindSummary(obj.name)
    if arm is not None:
        summary.unread = unread_modifier_settings(obj, arm)
    mesh = inputs.read_mesh(obj)  # read once for ownership, the bind and the skeleton
    rig = inputs.read_rig(arm) if arm is not None else None
    mesh_rig = inputs.mesh_rig(obj, arm, mesh.vertices, rig) if rig and rig.names else None
    summary.renamed = ownership.follow_renames(obj, rig)
    owned = ownership.has_ownership(obj)
    # Owners computed from another Ownership source than the one set now (the setting changed
    # since Segment) are computed again; faces assigned by hand keep their bone.
    changed = owned and s.owners_source not in ("", s.ownership)
    if arm is not None and (not owned or changed):
        say(0.0, "owners")
        was = s.owners_source
        report = ownership.assign(obj, arm, s.ownership, s.delta,
                                  lambda f, text: say(0.3 * f, text), mesh=mesh, rig=rig,
                                  mesh_rig=mesh_rig)
        s.bind_added_ownership = s.bind_added_ownership or not owned
        summary.ownership = report.summary()
        if changed:
            summary.ownership += (f" (computed again: Ownership is {s.ownership.title()}, the "
                                  f"stored owners were from {was.title()})")
    say(0.3, "reading")
    bound = inputs.read_bind_inputs(obj, record_rest, mesh, rig)
    if arm is None and not bound.targets:
        raise BindError(
            f"'{obj.name}' has no armature set: choose an armature, or pin vertices "
            f"(group '{s.pin_group}') to a target object"
        )
    names = bound.rig.names if bound.rig is not None else []
    if arm is not None and not names:
        raise BindError(f"armature '{arm.name}' has no deform bones (enable Deform on the "
                        "bones that should move the mesh)")
    owner = np.full(len(obj.data.polygons), -1, dtype=np.int64)
    skeleton = None
    if arm is not None:
        owner, completed = ownership.complete_stored(obj, bound, names)
        if owner is None:  # a new piece with no owner: assign again, keeping what was there
            ownership.assign(obj, arm, s.ownership, s.delta, mesh=mesh, rig=rig,
                             mesh_rig=mesh_rig)
            bound = inputs.read_bind_inputs(obj, record_rest, mesh, rig)
            owner, _ = ownership.complete_stored(obj, bound, names)
        elif completed:
            bound = inputs.read_bind_inputs(obj, record_rest, mesh, rig)
        skeleton = mesh_rig.skeleton
        owning = {names[b] for b in np.unique(owner[owner >= 0])}
        summary.renamed = [(a, b) for a, b in summary.renamed if b in owning]
        summary.owning = len(owning)
    # Solved where the rig's bones turn rigidly (an unapplied non-uniform scale undone).
    space = mesh_rig.space if skeleton is not None else None
    vertices = mesh_rig.points(bound.mesh.vertices) if skeleton is not None else \
        bound.mesh.vertices
    dim = 3 if s.force_3d or not is_planar_xy(vertices) else 2
    deformer = bind_decimated(
        vertices, bound.mesh.polygons, owner, skeleton, decimate, s.solve_vertices,
        energy=s.energy.lower(), beta=s.beta, bone_follow=s.bone_follow,
        pins=bound.pins, pin_drivers=bound.pin_drivers,
        external_drivers=len(bound.targets), twist=s.twist,
        **({"band": "bone", "blend_map": "joint", "joint_blend": s.joint_blend}
           if s.band == "BONE" else
           {"band": "limb", "blend_map": "face", "joint_blend": s.limb_blend,
            "bend_stretch": s.bend_stretch, "bend_volume": s.bend_volume,
            "joint_follow": s.joint_follow}),
        dim=dim, phi_dtype="float32",  # the output attribute is float32 (DESIGN.md §2)
        progress=lambda f, text: say(0.35 + 0.6 * f, text),
    )
    keys = None
    if bound.shape_keys is not None:
        offsets = bound.shape_keys.offsets
        keys = CarriedKeys(offsets if space is None else space.points(offsets),
                           vertex_bones(deformer, bound.mesh.weld_index, owner))
    core = MeshBinding(deformer, bound.mesh.weld_index,
                       bound.rig.rest_matrices if bound.rig is not None else None,
                       s.bone_mode, tuple(bound.target_rests), keys, space)
    registry.store(obj, registry.Binding(
        core=core, bone_names=names, armature=bound.armature, targets=bound.targets,
        key_names=bound.shape_keys.names if bound.shape_keys is not None else [],
        fingerprints=bound.fingerprints, n_vertices=len(obj.data.vertices),
        n_polygons=len(obj.data.polygons)))
    r = deformer.report
    summary.faces, summary.bones = len(obj.data.polygons), len(names)
    summary.seconds = time.perf_counter() - t0
    summary.path, summary.pieces, summary.rigid_pieces = r.path, r.pieces, r.rigid_pieces
    summary.solve_vertices, summary.vertices = r.solve_vertices, len(bound.mesh.vertices)
    # Bones that own no face are worth a word where this mesh's weights use them (their weight
    # is then not followed), not on a mesh made for other bones (an eye, a hair card).
    summary.unused_bones = [names[b] for b in r.unused_bones
                            if mesh_rig is not None and mesh_rig.weighted[b]]
    s.is_bound = True
    s.status_faces, s.status_bones = summary.faces, summary.bones
    s.status_solve_vertices = summary.solve_vertices
    s.bind_seconds = summary.seconds
    s.last_error = ""
    say(1.0, "bound")
    return summary


def bind(obj, progress=None):
    """The whole user-facing bind of one mesh: bind, live output on, the rig's Armature
    modifiers off, first solve. On failure everything it added is removed and it raises."""
    had_ownership = ownership.has_ownership(obj)
    from . import bake

    s = obj.simplex_deform
    had_armature = s.armature is not None
    try:
        summary = bind_object(obj, progress, record_rest=True)
        bake.remove_bake(obj)  # binding again means live output: a stale bake would hide it
        s.rig_exact = rig_gives_it(obj, registry.get(obj))
        summary.rig_exact = s.rig_exact
        if s.rig_exact:  # Blender's own modifier is our result: it stays on, nothing to solve
            output.remove_output(obj)
            enable_armature_modifiers(obj)
        else:
            output.add_modifier(obj)
            disable_armature_modifiers(obj)
            solve([obj])
        if s.last_error:
            raise BindError(s.last_error)
    except SimplexDeformError:
        if not had_ownership and s.bind_added_ownership:
            ownership.remove_ownership(obj)
            s.bind_added_ownership = False
        registry.forget(obj.name_full)
        if not had_armature and s.bind_adopted_armature:
            s.bind_adopted_armature = False
            s.armature = None
        raise
    return summary


def rig_gives_it(obj, binding):
    """True when Blender's Armature modifier gives exactly the bound result (DESIGN.md §1.5):
    every piece is owned by one bone and each vertex weighs on that bone alone, through one
    Armature modifier of the bound armature, first in the stack, using vertex groups only."""
    if binding is None or not binding.core.rigid or binding.armature is None:
        return False
    arm = obj.simplex_deform.armature
    mods = [m for m in obj.modifiers if m.type == "ARMATURE" and m.object == arm]
    if len(mods) != 1 or obj.modifiers[0] != mods[0]:
        return False
    m = mods[0]
    if not m.use_vertex_groups or m.use_bone_envelopes or m.vertex_group or m.use_multi_modifier:
        return False
    weights = mesh_io.vertex_group_weights(obj, binding.bone_names)
    return core_ownership.single_bone_weights(weights, binding.core.vertex_bone)


def enable_armature_modifiers(obj):
    """Turn the Armature modifiers bind turned off back on."""
    s = obj.simplex_deform
    for name in filter(None, s.disabled_modifiers.split("\t")):
        mod = obj.modifiers.get(name)
        if mod is not None:
            mod.show_viewport = True
            mod.show_render = True
    s.disabled_modifiers = ""


def unbind(obj):
    """Remove everything bind added; turn the Armature modifiers it disabled back on."""
    from . import bake

    s = obj.simplex_deform
    output.remove_output(obj)
    enable_armature_modifiers(obj)
    s.rig_exact = False
    bake.remove_bake(obj)
    if s.bind_added_ownership:
        ownership.remove_ownership(obj)
        s.bind_added_ownership = False
    s.is_bound = False
    registry.forget(obj.name_full)
    if s.bind_adopted_armature:
        s.bind_adopted_armature = False
        s.armature = None
    s.status_faces = s.status_bones = 0
    s.bind_seconds = s.frame_ms = 0.0
    s.last_error = ""


def disable_armature_modifiers(obj):
    """Turn off Armature modifiers using the bound armature; remember them for unbind."""
    s = obj.simplex_deform
    names = []
    for mod in obj.modifiers:
        if mod.type == "ARMATURE" and mod.object is not None and mod.object == s.armature and \
                (mod.show_viewport or mod.show_render):
            mod.show_viewport = False
            mod.show_render = False
            names.append(mod.name)
    previous = [n for n in s.disabled_modifiers.split("\t") if n]
    s.disabled_modifiers = "\t".join(previous + [n for n in names if n not in previous])


def solve(objects, depsgraph=None):
    """Deform bound meshes for the current pose and write their output: per armature one pose
    read and one core call (core.binding.deform_all), one write per mesh. Failures go to each
    object's last_error (and show the rest mesh); returns the objects written."""
    groups = {}  # (armature, bone names) -> [(obj, binding)]
    for obj in objects:
        if obj.mode == "EDIT":
            continue  # the output is not shown in Edit Mode; solve after it
        try:
            # Vertices or faces added or removed since the bind (a script, an add-on; Edit Mode
            # is caught on leaving it), or a bone it reads renamed or deleted: the binding is
            # stale, bind again (registry.refresh).
            registry.refresh(obj, ())
            b = registry.get(obj)
            if b is None:
                bind_object(obj)
                b = registry.get(obj)
        except SimplexDeformError as error:
            report_failure(obj, error)
            continue
        groups.setdefault((b.armature, tuple(b.bone_names)), []).append((obj, b))
    written = []
    for (armature, names), members in groups.items():
        t0 = time.perf_counter()
        pose = None
        try:
            if armature is not None:
                pose = inputs.read_pose(armature, list(names), depsgraph)
        except SimplexDeformError as error:
            for obj, _ in members:
                report_failure(obj, error)
            continue
        todo, frames, digests = [], [], []
        when = output.scene_frame(depsgraph)
        for obj, b in members:
            try:
                frame = inputs.read_frame(obj, b, pose, depsgraph)
            except SimplexDeformError as error:
                report_failure(obj, error)
                continue
            digest = b"".join(frame.digest_parts())
            if digest == b.last_inputs and output.has_positions(obj):
                if not output.has_positions(obj, when):
                    output.set_frame(obj, when)  # the same pose on another frame: ours
                    written.append(obj)
                continue
            todo.append((obj, b))
            frames.append(frame)
            digests.append((digest, when))
        try:
            positions = deform_all([b.core for _, b in todo], frames)
        except SimplexDeformError as error:
            for obj, _ in todo:
                report_failure(obj, error)
            continue
        for (obj, b), x, (digest, when) in zip(todo, positions, digests, strict=True):
            output.write_positions(obj, x, when)
            b.last_inputs = digest
            written.append(obj)
            if obj.simplex_deform.last_error:
                obj.simplex_deform.last_error = ""
        if todo:
            ms = 1e3 * (time.perf_counter() - t0) / len(todo)
            for obj, _ in todo:
                obj.simplex_deform.frame_ms = ms
    return written


def report_failure(obj, error):
    message = str(error)
    if obj.simplex_deform.last_error != message:
        obj.simplex_deform.last_error = message
        print(f"Simplex Deform: {obj.name}: {message}")
    registry.forget(obj.name_full)
    if obj.mode != "EDIT":
        output.clear_positions(obj.data)


def segment(obj, progress=None):
    """Compute and store which bone owns each face (faces assigned by hand are kept)."""
    check_bindable(obj)
    s = obj.simplex_deform
    if adopt_modifier_armature(obj):
        s.bind_adopted_armature = False  # the user's segmentation set it: unbind keeps it
    if s.armature is None:
        raise BindError("set an armature first")
    report = ownership.assign(obj, s.armature, s.ownership, s.delta, progress)
    s.bind_added_ownership = False  # the user asked for it: unbind keeps it
    registry.refresh(obj, ("mesh",))
    return report


# ---- which meshes an armature drives --------------------------------------------------------

def adopt_modifier_armature(obj):
    """No armature set: take the one the mesh's Armature modifier uses (as imported), if any;
    whether it did."""
    s = obj.simplex_deform
    if s.armature is None:
        found = next((m.object for m in obj.modifiers if m.type == "ARMATURE"
                      and m.object is not None and m.object.type == "ARMATURE"), None)
        if found is not None:
            s.armature = found
            return True
    return False


def deforming_armature(obj):
    """The armature of obj's first Armature modifier, else its armature parent, else None."""
    for mod in obj.modifiers:
        if mod.type == "ARMATURE" and mod.object is not None:
            return mod.object
    parent = obj.parent
    return parent if parent is not None and parent.type == "ARMATURE" else None


def custom_shapes(armature):
    """Objects used as bone display shapes (the glTF importer adds some): never bound."""
    return {pb.custom_shape.name_full for pb in armature.pose.bones if pb.custom_shape}


def rig_meshes(armature, scene):
    """(meshes the armature deforms through an Armature modifier, [(mesh, why left out)]) for
    the meshes of the scene related to the armature."""
    shapes = custom_shapes(armature)
    bound, left = [], []
    for obj in scene.objects:
        if obj.type != "MESH":
            continue
        deformed = deformed_by(obj, armature)
        why = None if deformed else moves_with_rig(obj, armature, shapes)
        if obj.name_full in shapes:
            left.append((obj, DISPLAY_SHAPE))
        elif deformed and len(obj.data.polygons) == 0:
            left.append((obj, "no faces"))
        elif deformed:
            bound.append(obj)
        elif why:
            left.append((obj, why))
        elif obj.parent == armature:
            left.append((obj, _follows(obj) or "parented to the armature without an Armature "
                                               "modifier: it already moves with it"))
    return bound, left


# Modifiers that make a mesh follow another object's deformed surface.
FOLLOWING_MODIFIERS = {"SURFACE_DEFORM": "Surface Deform", "MESH_DEFORM": "Mesh Deform",
                       "SHRINKWRAP": "Shrinkwrap"}


def _follows(obj):
    """Why a mesh with no Armature modifier moves anyway: it follows another mesh through a
    Surface Deform, Mesh Deform or Shrinkwrap modifier (a garment on a bound body), or None."""
    for mod in obj.modifiers:
        kind = FOLLOWING_MODIFIERS.get(mod.type)
        target = getattr(mod, "target", None) if kind else None
        if target is not None:
            return f"it follows '{target.name}' through its {kind} modifier '{mod.name}'"
    return None


SHAPES_NAMED = 3  # left_out_lines: bone display shapes named before "and N more"
HOLDING_FOLLOW = 3.0  # rigid_parts_line: a Joint Follow from which skins are held (README)


def rigid_parts_line(meshes, left_out, setting="Joint Follow"):
    """A word, after binding a rig's meshes, where parts that move exactly with their bones
    (kept on Blender's modifier, or parented to a bone) sit beside skins bound with a low
    Joint Follow: in strong poses such a skin lies 1–3% of the height off its bones, and the
    parts on it part from it (README, Real characters, "A layered character"). None if not.
    `setting`: how the caller names Joint Follow (the command line: --joint-follow)."""
    parts = {o.name: ownership.owning_bones(o) for o in meshes if o.simplex_deform.rig_exact}
    parts.update((o.name, {o.parent_bone}) for o, _ in left_out if o.parent_type == "BONE")
    skins = {o.name: ownership.owning_bones(o) for o in meshes if not o.simplex_deform.rig_exact
             and o.simplex_deform.joint_follow < HOLDING_FOLLOW}
    # Only parts on a bone that also moves some of a skin's faces (hair and eyes on the head).
    rigid = [n for n, bones in parts.items() if any(bones & b for b in skins.values())]
    skins = [n for n, bones in skins.items() if any(bones & b for b in parts.values())]
    if not rigid or not skins:
        return None
    return (f"{_listed(rigid)} move exactly with their bones, while the skin of "
            f"{_listed(skins)} can lie 1–3% of its height off its bones in strong poses: to "
            f"hold the skin under such parts, raise {setting} ({HOLDING_FOLLOW:g}–10)")


def _listed(names, shown=3, quote="'"):
    """'a', 'b', 'c' and N more: the first `shown` names."""
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(f"{quote}{n}{quote}" for n in names[:shown]) + more


def left_out_lines(left_out):
    """The lines saying which meshes were left alone and why: one per mesh, but one for all the
    bone display shapes (a Rigify rig has 80)."""
    shapes = [obj.name for obj, why in left_out if why == DISPLAY_SHAPE]
    lines = [f"left '{obj.name}' alone: {why}" for obj, why in left_out if why != DISPLAY_SHAPE]
    if len(shapes) == 1:
        lines.append(f"left '{shapes[0]}' alone: {DISPLAY_SHAPE}")
    elif shapes:
        lines.append(f"left {len(shapes)} bone display shapes alone "
                     f"({_listed(sorted(shapes), SHAPES_NAMED)})")
    return lines


def bind_meshes(meshes, armature, settings, say=print, progress=None):
    """Bind each mesh with the given settings (names of Object.simplex_deform properties);
    returns the summaries. Raises on the first failure, with the mesh's name."""
    summaries = []
    for obj in meshes:
        s = obj.simplex_deform
        s.armature = armature
        for key, value in settings.items():
            if value is not None:
                setattr(s, key, value)
        try:
            summaries.append(bind(obj, progress))
        except SimplexDeformError as error:
            text = str(error)  # named once: most messages already start with the mesh
            raise BindError(text if text.startswith(f"'{obj.name}'") else
                            f"'{obj.name}': {text}") from None
        say(summaries[-1].line())
    return summaries
