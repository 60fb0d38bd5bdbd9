"""Operators (DESIGN.md §2). Each reports errors in the UI and cancels, leaving data untouched."""

import bmesh
import bpy
from bpy.props import EnumProperty, FloatProperty

from ..core.errors import BindError, SimplexDeformError
from . import actions, ownership
from .progress import Progress
from .properties import DEFAULT_PIN_GROUP


def _mesh_object(context):
    obj = context.object
    return obj if obj is not None and obj.type == "MESH" else None


class _OnMesh:
    """Operators on the active mesh object."""

    @classmethod
    def poll(cls, context):
        return _mesh_object(context) is not None


class _InEditMode:
    """Operators on the active mesh object in Edit Mode."""

    @classmethod
    def poll(cls, context):
        obj = _mesh_object(context)
        return obj is not None and obj.mode == "EDIT"


def _fail(operator, obj, error):
    message = str(error)
    if obj is not None:
        obj.simplex_deform.last_error = message
    operator.report({"ERROR"}, message)
    return {"CANCELLED"}


def _report_summaries(operator, summaries, left_out=()):
    """One INFO line per bound mesh; a warning naming bones that own nothing, once."""
    for summary in summaries:
        unused, unread = summary.unused_bones, summary.unread
        summary.unused_bones, summary.unread = [], []
        operator.report({"INFO"}, summary.line())
        for note in unread:
            operator.report({"WARNING"}, f"'{summary.name}': {note}")
        if unused:
            operator.report({"WARNING"}, f"'{summary.name}': {actions.unused_bones_text(unused)}")
    for line in actions.left_out_lines(left_out):
        operator.report({"INFO"}, line)


class SIMPLEX_OT_bind(_OnMesh, bpy.types.Operator):
    """Bind the mesh to its armature: assign owners if needed, factorise, add the output"""

    bl_idname = "simplex_deform.bind"
    bl_label = "Bind"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = _mesh_object(context)
        try:
            with Progress(context, "Simplex Deform: bind") as progress:
                summary = actions.bind(obj, progress)
        except SimplexDeformError as error:
            return _fail(self, obj, error)
        _report_summaries(self, [summary])
        return {"FINISHED"}


def _rig_of(context):
    obj = context.object
    if obj is not None and obj.type == "ARMATURE":
        return obj
    if obj is not None and obj.type == "MESH":
        return obj.simplex_deform.armature or actions.deforming_armature(obj)
    return None


class SIMPLEX_OT_bind_rig(bpy.types.Operator):
    """Bind every mesh the armature deforms through an Armature modifier (meshes parented to
    bones already move with the rig and are left alone)"""

    bl_idname = "simplex_deform.bind_rig"
    bl_label = "Bind All Meshes of the Armature"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return _rig_of(context) is not None

    def execute(self, context):
        armature = _rig_of(context)
        meshes, left_out = actions.rig_meshes(armature, context.scene)
        if not meshes:
            return _fail(self, None, BindError(
                f"no mesh is deformed by '{armature.name}' through an Armature modifier"))
        try:
            with Progress(context, "Simplex Deform: bind") as progress:
                summaries = actions.bind_meshes(meshes, armature, {}, say=lambda line: None,
                                                progress=progress)
        except SimplexDeformError as error:
            return _fail(self, None, error)
        _report_summaries(self, summaries, left_out)
        note = actions.rigid_parts_line(meshes, left_out)
        if note:
            self.report({"INFO"}, note)
        return {"FINISHED"}


class SIMPLEX_OT_unbind(bpy.types.Operator):
    """Remove everything Bind added; the mesh, its modifiers and attributes are as before"""

    bl_idname = "simplex_deform.unbind"
    bl_label = "Unbind"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = _mesh_object(context)
        return obj is not None and obj.simplex_deform.is_bound

    def execute(self, context):
        actions.unbind(_mesh_object(context))
        return {"FINISHED"}


class SIMPLEX_OT_segment(_OnMesh, bpy.types.Operator):
    """Compute which deform bone owns each face, from the rig's weights or the geometry (see
    Ownership; faces assigned by hand are kept)"""

    bl_idname = "simplex_deform.segment"
    bl_label = "Segment"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = _mesh_object(context)
        s = obj.simplex_deform
        try:
            with Progress(context, "Simplex Deform: segment") as progress:
                report = actions.segment(obj, progress)
            if ownership.hide_segments(obj):
                ownership.show_segments(obj)
        except SimplexDeformError as error:
            return _fail(self, obj, error)
        s.last_error = ""
        delta = f", δ = {report.delta:.4g}" if report.delta else ""
        self.report({"INFO"}, f"Segmented {report.faces} faces into {len(s.bones)} bones "
                              f"({report.summary()}{delta})")
        return {"FINISHED"}


class SIMPLEX_OT_assign_faces(_InEditMode, bpy.types.Operator):
    """Give the selected faces to the armature's active bone and lock them"""

    bl_idname = "simplex_deform.assign_faces"
    bl_label = "Assign Faces to Active Bone"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = _mesh_object(context)
        arm = obj.simplex_deform.armature
        bone = arm.data.bones.active if arm is not None else None
        if bone is None:
            return _fail(self, obj, "set an armature and make one of its bones active")
        if not bone.use_deform:
            return _fail(self, obj, f"bone '{bone.name}' is not a deform bone")
        bm = bmesh.from_edit_mesh(obj.data)
        count = ownership.assign_selected_faces(obj, bone.name, bm)
        bmesh.update_edit_mesh(obj.data)
        self.report({"INFO"}, f"{count} faces assigned to '{bone.name}' and locked")
        return {"FINISHED"}


class SIMPLEX_OT_show_segments(bpy.types.Operator):
    """Colour the faces by owning bone (Solid view, Attribute colouring); run again to hide"""

    bl_idname = "simplex_deform.show_segments"
    bl_label = "Show Segments"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = _mesh_object(context)
        return obj is not None and obj.mode != "EDIT"

    def execute(self, context):
        obj = _mesh_object(context)
        if ownership.hide_segments(obj):
            return {"FINISHED"}
        try:
            ownership.show_segments(obj)
        except SimplexDeformError as error:
            return _fail(self, obj, error)
        screen = getattr(context, "screen", None)
        for area in (screen.areas if screen else ()):
            if area.type == "VIEW_3D":
                shading = area.spaces.active.shading
                if shading.type == "SOLID":
                    shading.color_type = "VERTEX"
        return {"FINISHED"}


class SIMPLEX_OT_set_energy(_OnMesh, bpy.types.Operator):
    """Switch the energy (and β) and re-factorise"""

    bl_idname = "simplex_deform.set_energy"
    bl_label = "Set Energy"
    bl_options = {"REGISTER", "UNDO"}

    energy: EnumProperty(items=[("ANCHOR", "Anchored", ""), ("BETA", "Translation (β)", "")])
    beta: FloatProperty(name="β", min=0.0, default=1.0)

    def execute(self, context):
        obj = _mesh_object(context)
        s = obj.simplex_deform
        s.energy = self.energy
        s.beta = self.beta  # the registry drops the binding; the next update binds once
        if s.is_bound:
            actions.solve([obj])
            if s.last_error:
                return _fail(self, obj, s.last_error)
        return {"FINISHED"}


def _edit_pin_group(obj, pin):
    """Selected vertices join (pin) or leave (unpin) the pin group; returns how many."""
    name = obj.simplex_deform.pin_group or DEFAULT_PIN_GROUP
    obj.simplex_deform.pin_group = name
    group = obj.vertex_groups.get(name) or obj.vertex_groups.new(name=name)
    bm = bmesh.from_edit_mesh(obj.data)
    layer = bm.verts.layers.deform.verify()
    count = 0
    for v in bm.verts:
        if not v.select:
            continue
        weights = v[layer]
        if pin:
            weights[group.index] = 1.0
            count += 1
        elif group.index in weights:
            del weights[group.index]
            count += 1
    bmesh.update_edit_mesh(obj.data)
    return count


class SIMPLEX_OT_pin(_InEditMode, bpy.types.Operator):
    """Pin the selected vertices (they join the pin group); re-factorises on leaving Edit Mode"""

    bl_idname = "simplex_deform.pin"
    bl_label = "Pin Vertices"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = _mesh_object(context)
        count = _edit_pin_group(obj, pin=True)
        self.report({"INFO"}, f"{count} vertices pinned (group '{obj.simplex_deform.pin_group}')")
        return {"FINISHED"}


class SIMPLEX_OT_unpin(_InEditMode, bpy.types.Operator):
    """Unpin the selected vertices (they leave the pin group)"""

    bl_idname = "simplex_deform.unpin"
    bl_label = "Unpin Vertices"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        count = _edit_pin_group(_mesh_object(context), pin=False)
        self.report({"INFO"}, f"{count} vertices unpinned")
        return {"FINISHED"}


class SIMPLEX_OT_hook_add(_OnMesh, bpy.types.Operator):
    """Add a hook: the vertices of a vertex group follow an object"""

    bl_idname = "simplex_deform.hook_add"
    bl_label = "Add Hook"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        _mesh_object(context).simplex_deform.hooks.add()
        return {"FINISHED"}


class SIMPLEX_OT_hook_remove(bpy.types.Operator):
    """Remove a hook"""

    bl_idname = "simplex_deform.hook_remove"
    bl_label = "Remove Hook"
    bl_options = {"REGISTER", "UNDO"}

    index: bpy.props.IntProperty()

    @classmethod
    def poll(cls, context):
        obj = _mesh_object(context)
        return obj is not None and len(obj.simplex_deform.hooks) > 0

    def execute(self, context):
        obj = _mesh_object(context)
        obj.simplex_deform.hooks.remove(self.index)
        if obj.simplex_deform.is_bound:
            from . import registry

            registry.refresh(obj, ("mesh",))
            obj.update_tag()
        return {"FINISHED"}


class SIMPLEX_OT_bake(bpy.types.Operator):
    """Bake the scene's frame range to a PC2 point cache read by a Mesh Cache modifier, so the
    file renders and exports without the extension"""

    bl_idname = "simplex_deform.bake"
    bl_label = "Bake to Point Cache"
    bl_options = {"REGISTER", "UNDO"}

    filepath: bpy.props.StringProperty(subtype="FILE_PATH", default="")

    @classmethod
    def poll(cls, context):
        obj = _mesh_object(context)
        return (obj is not None and obj.simplex_deform.is_bound and obj.mode != "EDIT"
                and not obj.simplex_deform.rig_exact)  # Blender's own modifier renders it

    def execute(self, context):
        from . import bake

        obj = _mesh_object(context)
        try:
            with Progress(context, "Simplex Deform: bake") as progress:
                path, frames = bake.bake_object(context.scene, obj, self.filepath or None,
                                                progress)
        except (SimplexDeformError, OSError) as error:
            return _fail(self, obj, error)
        self.report({"INFO"}, f"Baked {frames} frames to {path}")
        return {"FINISHED"}


CLASSES = (
    SIMPLEX_OT_bind,
    SIMPLEX_OT_bind_rig,
    SIMPLEX_OT_unbind,
    SIMPLEX_OT_segment,
    SIMPLEX_OT_assign_faces,
    SIMPLEX_OT_show_segments,
    SIMPLEX_OT_set_energy,
    SIMPLEX_OT_pin,
    SIMPLEX_OT_unpin,
    SIMPLEX_OT_hook_add,
    SIMPLEX_OT_hook_remove,
    SIMPLEX_OT_bake,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
