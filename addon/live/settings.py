"""Live-mode settings saved with the scene (Scene.dualpose_live). No torch import here:
the panel must draw, and say what is missing, on a Blender without PyTorch."""
import bpy


class DualPoseLiveSettings(bpy.types.PropertyGroup):
    model: bpy.props.StringProperty(name="Model", subtype="FILE_PATH",
                                    description="Checkpoint (.pt); empty: each sensor drives its own segment")
    ahead: bpy.props.IntProperty(name="Frames ahead", min=0, max=30, default=0,
                                 description="Show the prediction this many 60 Hz frames ahead (latency compensation)")
    ghost: bpy.props.BoolProperty(name="Ghost", default=False,
                                  description="Show the prediction 0.5 s ahead as a wire copy of the armature")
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


CLASSES = (DualPoseLiveSettings,)


def register():
    bpy.types.Scene.dualpose_live = bpy.props.PointerProperty(type=DualPoseLiveSettings)


def unregister():
    from . import loop
    loop.stop_current()  # no reader thread or timer outlives the add-on
    del bpy.types.Scene.dualpose_live
