"""The DualPose tab in the 3D viewport sidebar: sensors, synthesis, training, baking."""
import bpy

from ..core import torch_env
from .preferences import DUALPOSE_OT_install_torch


class _Tab:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DualPose"


def _armature(context):
    obj = context.active_object
    return obj if obj is not None and obj.type == "ARMATURE" else None


class DUALPOSE_PT_main(_Tab, bpy.types.Panel):
    bl_label = "DualPose"
    bl_idname = "DUALPOSE_PT_main"

    def draw(self, context):
        layout = self.layout
        if torch_env.torch_version() is None:
            layout.label(text="PyTorch is missing: no model can run", icon="ERROR")
            layout.operator(DUALPOSE_OT_install_torch.bl_idname, icon="IMPORT")
        obj = _armature(context)
        if obj is None:
            layout.label(text="Select an armature", icon="INFO")
            return
        rig = obj.dualpose
        row = layout.row(align=True)
        row.prop(rig, "layout", text="")
        row.operator("dualpose.place_imus", icon="EMPTY_ARROWS").layout = rig.layout
        if rig.sensors:
            row.operator("dualpose.remove_imus", text="", icon="X")
            col = layout.column(align=True)
            for s in rig.sensors:
                col.label(text=f"{s.site}: {s.bone}", icon="OUTLINER_OB_EMPTY")
            layout.operator("dualpose.synthesize", icon="GRAPH")
        layout.operator("dualpose.edit_bone_map", icon="BONE_DATA")
        if rig.bone_map:
            box = layout.box()
            box.label(text="Bones by hand (canonical joint: bone)")
            for entry in rig.bone_map:
                box.prop_search(entry, "bone", obj.data, "bones", text=entry.joint)


class DUALPOSE_PT_train(_Tab, bpy.types.Panel):
    bl_label = "Train"
    bl_idname = "DUALPOSE_PT_train"
    bl_parent_id = "DUALPOSE_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        if torch_env.torch_version() is None:
            layout.label(text="Training needs PyTorch (see above)", icon="ERROR")
            return
        s = context.scene.dualpose
        for prop in ("data_dir", "arch", "layers", "epochs", "model_out"):
            layout.prop(s, prop)
        layout.operator("dualpose.train", icon="PLAY")
        if s.status:
            layout.label(text=s.status)


class DUALPOSE_PT_bake(_Tab, bpy.types.Panel):
    bl_label = "Predict and Bake"
    bl_idname = "DUALPOSE_PT_bake"
    bl_parent_id = "DUALPOSE_PT_main"

    @classmethod
    def poll(cls, context):
        return _armature(context) is not None

    def draw(self, context):
        layout = self.layout
        if torch_env.torch_version() is None:
            layout.label(text="Baking needs PyTorch (see above)", icon="ERROR")
            return
        s = context.scene.dualpose
        for prop in ("model", "frames", "mode", "interpolation"):
            layout.prop(s, prop)
        row = layout.row(align=True)
        row.operator("dualpose.show_prediction", icon="CURVE_PATH")
        row.operator("dualpose.bake", icon="KEYFRAME")


CLASSES = (DUALPOSE_PT_main, DUALPOSE_PT_train, DUALPOSE_PT_bake)
