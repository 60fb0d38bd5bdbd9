"""Where the extension is not running (DESIGN.md §2): saved files play Blender's own result.

A bound mesh's Armature modifiers (the ones bind turned off, `disabled_modifiers`) are turned on
in the file as it is written, and placed before the output modifier, which sets the solved
positions only on the frame they belong to and otherwise passes the Armature result through. The
running extension turns them off again right after saving and after loading, so playback pays
nothing for them. A baked mesh keeps them off: its point cache already is the whole result.
"""

import bpy
from bpy.app.handlers import persistent

from . import output
from .handlers import remove_handler


def disabled_armatures(obj):
    """The Armature modifiers bind turned off on `obj`, in stack order."""
    names = set(filter(None, obj.simplex_deform.disabled_modifiers.split("\t")))
    return [m for m in obj.modifiers if m.type == "ARMATURE" and m.name in names]


def _bound(objects):
    return [o for o in objects if o.type == "MESH" and o.simplex_deform.is_bound
            and not o.simplex_deform.baked and output.find_modifier(o) is not None]


def fall_back(obj):
    """Turn the Armature modifiers on, before the output modifier (Blender's own result)."""
    mods = disabled_armatures(obj)
    if not mods:
        return
    for mod in mods:
        mod.show_viewport = mod.show_render = True
    live = output.find_modifier(obj)
    stack = list(obj.modifiers)
    last = max(stack.index(m) for m in mods)
    if stack.index(live) < last:
        obj.modifiers.move(stack.index(live), last)


def take_over(obj):
    """Turn the Armature modifiers off again: the extension's own solve is the result."""
    for mod in disabled_armatures(obj):
        if mod.show_viewport or mod.show_render:
            mod.show_viewport = mod.show_render = False


def _objects():
    """bpy.data.objects, or () while Blender restricts data access (at start-up)."""
    try:
        return list(bpy.data.objects)
    except AttributeError:
        return ()


@persistent
def on_save_pre(*_args):
    for obj in _bound(_objects()):
        fall_back(obj)


@persistent
def on_save_post(*_args):
    for obj in _bound(_objects()):
        take_over(obj)


@persistent
def on_load_post(*_args):
    if bpy.data.node_groups.get(output.NODE_GROUP) is not None:
        output.node_group()  # a file from an older version: rebuild its group in place
    for obj in _bound(_objects()):
        take_over(obj)


HANDLERS = [("save_pre", on_save_pre), ("save_post", on_save_post),
            ("load_post", on_load_post)]
if hasattr(bpy.app.handlers, "save_post_fail"):  # Blender 4.2+: a failed save
    HANDLERS.append(("save_post_fail", on_save_post))


def register():
    for name, function in HANDLERS:
        remove_handler(name, function).append(function)
    for obj in _bound(_objects()):  # enabled with a file open
        take_over(obj)


def unregister():
    for name, function in HANDLERS:
        remove_handler(name, function)
    for obj in _bound(_objects()):  # the extension stops: the rig's own result from now on
        fall_back(obj)
