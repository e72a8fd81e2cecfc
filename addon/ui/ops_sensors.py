"""Operators: thin wrappers that report errors and leave the scene unchanged on failure."""
import pathlib

import bpy

from ...model.base.errors import DualPoseError


def fail(op, exc):
    """Report an error the way every DualPose operator does, and cancel."""
    op.report({"ERROR"}, str(exc))
    return {"CANCELLED"}


class DUALPOSE_OT_place_imus(bpy.types.Operator):
    """Place virtual IMUs on the active armature (one Empty per site, parented to its bone)"""
    bl_idname = "dualpose.place_imus"
    bl_label = "Place IMUs"
    bl_options = {"REGISTER", "UNDO"}

    layout: bpy.props.EnumProperty(name="Layout", items=[("6", "6", ""), ("8", "8", ""), ("10", "10", ""),
                                                          ("12", "12", "")], default="6")

    @classmethod
    def poll(cls, context):
        return context.active_object is not None

    def execute(self, context):
        from ..blender import sensors  # torch-based: loaded on use, so the add-on registers without torch
        try:
            placed = sensors.place(context.active_object, int(self.layout))
        except (DualPoseError, ValueError) as exc:
            return fail(self, exc)
        self.report({"INFO"}, f"Placed {len(placed)} IMUs")
        return {"FINISHED"}


class DUALPOSE_OT_remove_imus(bpy.types.Operator):
    """Remove the active armature's virtual IMUs"""
    bl_idname = "dualpose.remove_imus"
    bl_label = "Remove IMUs"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and len(obj.dualpose.sensors) > 0

    def execute(self, context):
        from ..blender import sensors
        sensors.remove(context.active_object)
        return {"FINISHED"}


class DUALPOSE_OT_synthesize(bpy.types.Operator):
    """Synthesize IMU streams from the active armature's action and save a dataset clip"""
    bl_idname = "dualpose.synthesize"
    bl_label = "Synthesize IMU"

    directory: bpy.props.StringProperty(name="Folder", subtype="DIR_PATH")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and len(obj.dualpose.sensors) > 0

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        from ...model.base import dataset
        from ..blender import sensors, synth
        from ..core.progress import Progress
        obj = context.active_object
        try:
            frames = int(obj.animation_data.action.frame_range[1]) if obj.animation_data and \
                obj.animation_data.action else 1
            with Progress("synth", frames, context.window_manager) as progress:
                sensors.sync_offsets(obj)   # the user may have moved an Empty
                clip = synth.synthesize(obj, progress=progress)
                path = dataset.save_clip(clip, pathlib.Path(bpy.path.abspath(self.directory)))
        except (DualPoseError, ValueError) as exc:
            return fail(self, exc)
        self.report({"INFO"}, f"Wrote {path}")
        return {"FINISHED"}


class DUALPOSE_OT_edit_bone_map(bpy.types.Operator):
    """List every canonical joint with its detected bone, to assign or correct bones by hand"""
    bl_idname = "dualpose.edit_bone_map"
    bl_label = "Assign Bones by Hand"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE"

    def execute(self, context):
        from ...model.base import skeleton
        from ...model.synthesis import bonemap
        from ..blender import rig
        obj = context.active_object
        try:
            found = bonemap.detect(rig.bone_tuples(obj))
        except bonemap.BoneMapError:
            found = {}
        current = {e.joint: e.bone for e in obj.dualpose.bone_map}
        obj.dualpose.bone_map.clear()
        for joint in skeleton.JOINTS:
            entry = obj.dualpose.bone_map.add()
            entry.joint = joint
            entry.bone = current.get(joint) or found.get(joint) or ""
        return {"FINISHED"}


CLASSES = (DUALPOSE_OT_place_imus, DUALPOSE_OT_remove_imus, DUALPOSE_OT_synthesize, DUALPOSE_OT_edit_bone_map)
