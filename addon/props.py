"""Data saved with the .blend: sensors, bone-map overrides, bindings, calibration."""
import bpy

from ..model import skeleton

BAKE_MODES = ("new-action", "insert", "replace")
_SITES = [(s, s.replace("_", " ").title(), "") for s in skeleton.SITE_SEGMENT]
_JOINTS = [(j, j.replace("_", " ").title(), "") for j in skeleton.JOINTS]


class DualPoseSensor(bpy.types.PropertyGroup):
    site: bpy.props.EnumProperty(name="Site", items=_SITES)
    bone: bpy.props.StringProperty(name="Bone", description="Bone the sensor is strapped to")
    offset: bpy.props.FloatVectorProperty(name="Offset", size=(4, 4), subtype="MATRIX",
                                          description="Sensor transform in the bone's pose space")
    empty: bpy.props.PointerProperty(name="Empty", type=bpy.types.Object)
    port: bpy.props.StringProperty(name="Port", description="Serial port (or URL) of this sensor")
    sensor_id: bpy.props.IntProperty(name="Sensor id", min=0, max=255,
                                     description="Id of this sensor on a hub port")
    calibration: bpy.props.FloatVectorProperty(name="R_SB", size=9, default=(1, 0, 0, 0, 1, 0, 0, 0, 1),
                                               description="Sensor-to-bone rotation from calibration")


class DualPoseJointBone(bpy.types.PropertyGroup):
    joint: bpy.props.EnumProperty(name="Joint", items=_JOINTS)
    bone: bpy.props.StringProperty(name="Bone", description="Bone playing this canonical joint")


class DualPoseRig(bpy.types.PropertyGroup):
    sensors: bpy.props.CollectionProperty(type=DualPoseSensor)
    bone_map: bpy.props.CollectionProperty(type=DualPoseJointBone)
    layout: bpy.props.EnumProperty(name="Layout", items=[(str(n), f"{n} sensors", "") for n in skeleton.LAYOUTS],
                                   default="6")
    protocol: bpy.props.EnumProperty(name="Protocol", items=[
        ("witmotion", "WitMotion", "WitMotion standard protocol, one port per sensor"),
        ("bno08x-rvc", "BNO08x RVC", "BNO08x UART-RVC, one port per sensor"),
        ("hub-bin", "Hub (binary)", "DualPose hub, binary frames, one port"),
        ("hub-csv", "Hub (CSV)", "DualPose hub, CSV lines, one port")], default="witmotion")
    baud: bpy.props.IntProperty(name="Baud", default=115200, min=1200)
    heading: bpy.props.FloatVectorProperty(name="R_MI", size=9, default=(1, 0, 0, 0, 1, 0, 0, 0, 1),
                                           description="Heading alignment from calibration")
    calibrated: bpy.props.BoolProperty(name="Calibrated", default=False)


CLASSES = (DualPoseSensor, DualPoseJointBone, DualPoseRig)


def register():
    bpy.types.Object.dualpose = bpy.props.PointerProperty(type=DualPoseRig)


def unregister():
    del bpy.types.Object.dualpose
