"""Every PropertyGroup: data saved with the .blend (sensors, bone-map overrides, port bindings,
calibration) and the scene's model and live settings. No torch import here: the panels must
draw, and say what is missing, on a Blender without PyTorch."""
import bpy

from ...model.base import skeleton
from ...model.training.recipe import Recipe
from ..blender.animdata import BAKE_MODES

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

RECIPE = Recipe()   # the training fields' defaults are the recipe's own


class DualPoseSettings(bpy.types.PropertyGroup):
    data_dir: bpy.props.StringProperty(name="Data", subtype="DIR_PATH", description="Folder of synthesized clips")
    model_out: bpy.props.StringProperty(name="Save as", subtype="FILE_PATH", default="//dualpose_model.pt")
    arch: bpy.props.EnumProperty(name="Network", items=[("dual", "Dual attention", ""),
                                                          ("seq", "Sequential attention", ""),
                                                          ("birnn", "BiRNN", "")], default=RECIPE.arch)
    layers: bpy.props.EnumProperty(name="Layers", items=[("1", "1", ""), ("3", "3", ""), ("6", "6", "")],
                                   default=str(RECIPE.layers))
    epochs: bpy.props.IntProperty(name="Epochs", default=RECIPE.epochs, min=1)
    model: bpy.props.StringProperty(name="Model", subtype="FILE_PATH",
                                    description="Checkpoint for baking (empty: the bundled one)")
    frames: bpy.props.IntProperty(name="Frames", default=30, min=1, max=30)
    mode: bpy.props.EnumProperty(name="Mode", items=[(m, m.replace("-", " ").title(), "") for m in BAKE_MODES])
    interpolation: bpy.props.EnumProperty(name="Interpolation", items=[
        ("LINEAR", "Linear", ""), ("BEZIER", "Bezier", ""), ("CONSTANT", "Constant", "")])
    progress: bpy.props.FloatProperty(name="Progress", subtype="PERCENTAGE", min=0, max=100)
    status: bpy.props.StringProperty(name="Status")

def _set_root_motion(mode):
    from ..core import loop
    lp = loop.current()
    if lp is not None:
        lp.session.root_motion.set_mode(mode)


class DualPoseLiveSettings(bpy.types.PropertyGroup):
    model: bpy.props.StringProperty(name="Model", subtype="FILE_PATH",
                                    description="Checkpoint (.pt); empty: the bundled one")
    direct: bpy.props.BoolProperty(name="No network (direct)", default=False,
                                   description="Each sensor's rotation drives its own segment, no model runs")
    ahead: bpy.props.IntProperty(name="Frames ahead", min=0, max=30, default=0,
                                 description="Show the prediction this many 60 Hz frames ahead (latency compensation)")
    ghost: bpy.props.BoolProperty(name="Ghost", default=False,
                                  description="Show the prediction 0.5 s ahead as a wire copy of the armature")
    root_motion: bpy.props.EnumProperty(
        name="Root motion", default="world", update=lambda self, _ctx: _set_root_motion(self.root_motion),
        items=[("world", "World", "The avatar travels through the scene (foot contact + root velocity)"),
               ("in_place", "In place", "The avatar walks on the spot")])
    pose: bpy.props.EnumProperty(name="Pose", items=[("tpose", "T-pose", "Arms out sideways"),
                                                     ("npose", "N-pose", "Arms down, palms on the thighs")])
    heading: bpy.props.EnumProperty(name="Heading", items=[
        ("mean", "All sensors", "Least-squares heading over every sensor"),
        ("pelvis", "Pelvis", "The pelvis sensor's heading"),
        ("none", "Sensor frame", "The sensors' own frame is the world (replays, emulators)")])
    countdown: bpy.props.FloatProperty(name="Countdown", min=0.0, max=30.0, default=3.0, unit="TIME_ABSOLUTE")
    hold: bpy.props.FloatProperty(name="Hold", min=0.5, max=10.0, default=2.0, unit="TIME_ABSOLUTE")
    take: bpy.props.StringProperty(name="Take file", subtype="FILE_PATH", default="//live.take",
                                   description="Where Record writes the raw take")


CLASSES = (DualPoseSensor, DualPoseJointBone, DualPoseRig, DualPoseSettings, DualPoseLiveSettings)


def register():
    bpy.types.Object.dualpose = bpy.props.PointerProperty(type=DualPoseRig)
    bpy.types.Scene.dualpose = bpy.props.PointerProperty(type=DualPoseSettings)
    bpy.types.Scene.dualpose_live = bpy.props.PointerProperty(type=DualPoseLiveSettings)


def unregister():
    del bpy.types.Scene.dualpose_live
    del bpy.types.Scene.dualpose
    del bpy.types.Object.dualpose
