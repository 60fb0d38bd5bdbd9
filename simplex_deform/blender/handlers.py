"""Persistent handlers (DESIGN.md §2): frame changes (playback and `blender -b ... -a`), live
posing, edits of a bound mesh, and file load / undo / redo rebuilding the in-memory state."""

import bpy
from bpy.app.handlers import persistent

from ..core.errors import SimplexDeformError
from . import output, state

_self_written = set()  # objects whose geometry update we caused by writing the output
_render_lock = {}  # scene name -> use_lock_interface before the render started


def bound_objects(scene):
    return [o for o in scene.objects if o.type == "MESH" and o.simplex_deform.is_bound]


def solve(obj, depsgraph=None):
    """Solve one object; failures go to last_error and show the rest mesh, never raise."""
    try:
        state.solve_object(obj, depsgraph)
        if obj.simplex_deform.last_error:
            obj.simplex_deform.last_error = ""
    except (SimplexDeformError, ValueError) as error:
        report_failure(obj, error)
    _self_written.add(obj.name_full)


def report_failure(obj, error):
    message = str(error)
    if obj.simplex_deform.last_error != message:
        obj.simplex_deform.last_error = message
        print(f"Simplex Deform: {obj.name}: {message}")
    state.forget(obj.name_full)
    if obj.mode != "EDIT":
        output.clear_positions(obj.data)


@persistent
def on_frame_change(scene, depsgraph=None):
    objects = bound_objects(scene)
    for obj in objects:
        solve(obj, depsgraph)
    if objects and depsgraph is not None and depsgraph.mode == "RENDER":
        # A render evaluates its own depsgraph before this handler: re-evaluate what we wrote.
        depsgraph.update()


@persistent
def on_depsgraph_update(scene, depsgraph):
    """Re-solve meshes whose armature, pin object or own transform changed (posing, moving);
    re-bind a mesh whose rest data or settings changed (checked by fingerprint)."""
    if bpy.app.is_job_running("RENDER"):
        return
    moved = set()
    edited = set()
    for update in depsgraph.updates:
        obj = update.id if isinstance(update.id, bpy.types.Object) else None
        if obj is None:
            continue
        name = obj.original.name_full if obj.original else obj.name_full
        if update.is_updated_geometry and obj.type == "MESH":
            if name in _self_written:
                _self_written.discard(name)
            else:
                edited.add(name)
        if update.is_updated_transform or update.is_updated_geometry:
            moved.add(name)
    if not moved and not edited:
        return
    for obj in bound_objects(scene):
        s = obj.simplex_deform
        drivers = {obj.name_full}
        if s.armature is not None:
            drivers.add(s.armature.name_full)
        if s.pin_object is not None:
            drivers.add(s.pin_object.name_full)
        if obj.name_full in edited and obj.mode != "EDIT":
            try:
                if state.is_stale(obj):
                    state.forget(obj.name_full)
            except (SimplexDeformError, ValueError) as error:
                report_failure(obj, error)
                continue
            solve(obj, depsgraph)
        elif drivers & moved and obj.name_full not in edited:
            solve(obj, depsgraph)


@persistent
def on_load(*_args):
    state.clear()
    _self_written.clear()


@persistent
def on_undo_redo(*_args):
    state.clear()
    _self_written.clear()


@persistent
def on_render_init(scene, *_args):
    """Lock the interface while rendering: writing mesh data from a handler during a render
    crashes Blender otherwise (DESIGN.md §2)."""
    _render_lock[scene.name] = scene.render.use_lock_interface
    scene.render.use_lock_interface = True


@persistent
def on_render_end(scene, *_args):
    if scene.name in _render_lock:
        scene.render.use_lock_interface = _render_lock.pop(scene.name)


HANDLERS = (
    ("frame_change_post", on_frame_change),
    ("depsgraph_update_post", on_depsgraph_update),
    ("load_post", on_load),
    ("undo_post", on_undo_redo),
    ("redo_post", on_undo_redo),
    ("render_init", on_render_init),
    ("render_complete", on_render_end),
    ("render_cancel", on_render_end),
)


def register():
    for name, function in HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        # Reload-safe: drop a previous version of the same handler.
        for h in [h for h in handlers if getattr(h, "__name__", "") == function.__name__
                  and getattr(h, "__module__", "") == function.__module__]:
            handlers.remove(h)
        handlers.append(function)


def unregister():
    for name, function in HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        for h in [h for h in handlers if getattr(h, "__name__", "") == function.__name__
                  and getattr(h, "__module__", "") == function.__module__]:
            handlers.remove(h)
    state.clear()
