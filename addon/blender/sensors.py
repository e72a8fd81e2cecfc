"""Placing virtual IMUs: one Empty per site, parented to its bone."""
import bpy
import torch
from mathutils import Matrix

from ...model.base import skeleton
from ...model.base.errors import DualPoseError
from ...model.synthesis import bonemap, placement
from . import rig
from .binding import Binding

PREFIX = "IMU."


def _matrix(t):
    return Matrix([[float(v) for v in row] for row in t])


def offset_matrix(sensor):
    return Matrix(sensor.offset)


def place(obj, layout=6, collection=None):
    """Create (or refresh) the sensors of `layout` on armature `obj`; returns them.

    Nothing is created when a site has no bone: the error lists the missing ones.
    """
    rig.require_armature(obj)
    rig.check_scale(obj)
    sites = skeleton.layout(int(layout))
    binding = Binding(obj)
    site_bones = bonemap.sites_from_map(binding.joint_map, sites)
    world = placement.sensor_world_rest(binding.retarget, binding.rest_head, sites)
    remove(obj)
    collection = collection or (obj.users_collection[0] if obj.users_collection else bpy.context.scene.collection)
    obj.dualpose.layout = str(layout)
    for site, m in zip(sites, world, strict=True):
        bone = site_bones[site]
        offset = _matrix(torch.linalg.inv(binding.reference[bone]) @ m)
        empty = bpy.data.objects.new(PREFIX + site, None)
        empty.empty_display_type = "ARROWS"
        empty.empty_display_size = 0.08 / max(obj.matrix_world.to_scale()) / max(_unit(obj), 1e-6)
        empty.show_name = True
        empty.show_in_front = True
        collection.objects.link(empty)
        empty.parent = obj
        empty.parent_type = "BONE"
        empty.parent_bone = bone
        empty.matrix_parent_inverse = Matrix.Identity(4)
        # Bone parenting measures from the bone's tail.
        empty.matrix_basis = Matrix.Translation((0, -obj.data.bones[bone].length, 0)) @ offset
        s = obj.dualpose.sensors.add()
        s.site, s.bone, s.empty = site, bone, empty
        s.offset = offset
    return list(obj.dualpose.sensors)


def _unit(obj):
    return rig.unit_scale(obj)


def remove(obj):
    """Delete the armature's sensors and their Empties."""
    for s in obj.dualpose.sensors:
        if s.empty and s.empty.name in bpy.data.objects:
            bpy.data.objects.remove(s.empty, do_unlink=True)
    obj.dualpose.sensors.clear()


def sync_offsets(obj):
    """Read back offsets from Empties the user moved (sensor world = arm @ pose bone @ offset)."""
    for s in obj.dualpose.sensors:
        e = s.empty
        if e is None or e.parent != obj or e.parent_bone != s.bone:
            continue
        length = obj.data.bones[s.bone].length
        s.offset = Matrix.Translation((0, length, 0)) @ e.matrix_parent_inverse @ e.matrix_basis


def sensor_table(obj, sites=None):
    """(sites, bones, offsets [N, 4, 4]) of the placed sensors, in layout order. Reads only:
    Empties the user moved count once an operator has run ``sync_offsets``."""
    by_site = {s.site: s for s in obj.dualpose.sensors}
    if not by_site:
        raise DualPoseError(f"'{obj.name}' has no virtual IMUs: place them first (DualPose > Place IMUs)")
    sites = sites or skeleton.layout(int(obj.dualpose.layout))
    missing = [s for s in sites if s not in by_site]
    if missing:
        raise DualPoseError(f"'{obj.name}' has no sensor on {', '.join(missing)}: place the layout again")
    offsets = torch.stack([rig.to_tensor(offset_matrix(by_site[s])) for s in sites])
    return list(sites), [by_site[s].bone for s in sites], offsets
