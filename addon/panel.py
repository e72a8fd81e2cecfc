"""The DualPose tab in the 3D viewport sidebar."""
import bpy

from . import torch_env
from .preferences import DUALPOSE_OT_install_torch


class DUALPOSE_PT_main(bpy.types.Panel):
    bl_label = "DualPose"
    bl_idname = "DUALPOSE_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DualPose"

    def draw(self, context):
        layout = self.layout
        if torch_env.torch_version() is None:
            layout.label(text="PyTorch is missing", icon="ERROR")
            layout.operator(DUALPOSE_OT_install_torch.bl_idname, icon="IMPORT")
        obj = context.active_object
        if obj is None or obj.type != "ARMATURE":
            layout.label(text="Select an armature", icon="INFO")


CLASSES = (DUALPOSE_PT_main,)
