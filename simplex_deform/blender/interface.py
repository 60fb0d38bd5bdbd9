"""The panel (Properties editor, Object Data tab of a mesh) and the edit-mode menu entries."""

import bpy


class SIMPLEX_PT_deform(bpy.types.Panel):
    bl_label = "Simplex Deform"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "data"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type == "MESH"

    def draw(self, context):
        obj = context.object
        s = obj.simplex_deform
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "armature")
        col = layout.column(heading="Ownership")
        col.prop(s, "ownership")
        sub = col.column()
        sub.active = s.ownership != "WEIGHTS"
        sub.prop(s, "delta")
        row = col.row(align=True)
        row.operator("simplex_deform.segment")
        row.operator("simplex_deform.show_segments", text="Show / Hide")
        if obj.mode == "EDIT":
            col.operator("simplex_deform.assign_faces")
        col = layout.column(heading="Deformation")
        col.prop(s, "energy")
        sub = col.column()
        sub.active = s.energy == "BETA"
        sub.prop(s, "beta")
        col.prop(s, "bone_follow")
        col.prop(s, "bone_mode")
        col.prop(s, "twist")
        col.prop(s, "band")
        col.prop(s, "joint_blend" if s.band == "BONE" else "limb_blend")
        if s.band == "LIMB":
            col.prop(s, "bend_stretch")
            col.prop(s, "bend_volume")
            sub = col.column()
            sub.active = s.bone_follow == 0  # Bone Follow turns it off
            sub.prop(s, "joint_follow")
        col.prop(s, "solve_vertices")
        col.prop(s, "force_3d")
        col = layout.column(heading="Pins")
        col.prop_search(s, "pin_group", obj, "vertex_groups")
        col.prop(s, "pin_target")
        if s.pin_target == "OBJECT":
            col.prop(s, "pin_object")
        if obj.mode == "EDIT":
            row = col.row(align=True)
            row.operator("simplex_deform.pin", text="Pin")
            row.operator("simplex_deform.unpin", text="Unpin")
        for index, hook in enumerate(s.hooks):
            row = col.row(align=True)
            row.prop_search(hook, "group", obj, "vertex_groups", text="Hook")
            row.prop(hook, "object", text="")
            row.operator("simplex_deform.hook_remove", text="", icon="X").index = index
        col.operator("simplex_deform.hook_add", icon="ADD")
        row = layout.row(align=True)
        row.scale_y = 1.3
        row.operator("simplex_deform.bind", text="Re-bind" if s.is_bound else "Bind")
        row.operator("simplex_deform.unbind")
        layout.operator("simplex_deform.bind_rig", icon="ARMATURE_DATA")
        row = layout.row()
        row.enabled = s.is_bound
        row.operator("simplex_deform.bake", icon="FILE_CACHE")
        box = layout.box()
        if s.is_bound:
            box.label(text=f"Bound: {s.status_faces} faces, {s.status_bones} bones",
                      icon="CHECKMARK")
            box.label(text=f"Bind {s.bind_seconds:.2f} s, frame {s.frame_ms:.1f} ms")
            if s.status_solve_vertices:
                box.label(text=f"Solved on a copy of {s.status_solve_vertices} vertices")
            if s.rig_exact:
                box.label(text="Every piece moves with one bone: Blender's Armature "
                               "modifier does it", icon="INFO")
        else:
            box.label(text="Not bound")
        if s.baked:
            box.label(text=f"Playing the point cache {s.bake_path}", icon="FILE_CACHE")
        if s.last_error:
            box.label(text=s.last_error, icon="ERROR")


def draw_vertex_menu(self, context):
    """Pin / Unpin in the edit-mode vertex menus."""
    layout = self.layout
    layout.separator()
    layout.operator("simplex_deform.pin")
    layout.operator("simplex_deform.unpin")


CLASSES = (SIMPLEX_PT_deform,)
MENUS = ("VIEW3D_MT_edit_mesh_context_menu", "VIEW3D_MT_edit_mesh_vertices")


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    for menu in MENUS:
        getattr(bpy.types, menu).append(draw_vertex_menu)


def unregister():
    for menu in MENUS:
        getattr(bpy.types, menu).remove(draw_vertex_menu)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
