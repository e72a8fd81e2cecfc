"""Add-on preferences: torch status, Install PyTorch, compute device."""
import bpy

from ...model.base.errors import DualPoseError
from ..core import paths, torch_env
from .ops_sensors import fail


def _device_items(self, context):
    return [(d, d.upper(), f"Run the model on {d}") for d in torch_env.available_devices()]


class DUALPOSE_OT_install_torch(bpy.types.Operator):
    """Install PyTorch into DualPose's user folder with pip (runs in the background)"""
    bl_idname = "dualpose.install_torch"
    bl_label = "Install PyTorch"

    _proc = None
    _timer = None

    def execute(self, context):
        try:
            self._proc = torch_env.start_install(bpy.app.online_access, bpy.app.online_access_override)
        except DualPoseError as exc:
            return fail(self, exc)
        self._timer = context.window_manager.event_timer_add(0.5, window=context.window)
        context.window_manager.modal_handler_add(self)
        self.report({"INFO"}, "Installing PyTorch (this downloads several GB)...")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._proc.terminate()
            return self._end(context, {"WARNING"}, "PyTorch install cancelled", {"CANCELLED"})
        if event.type != "TIMER" or self._proc.poll() is None:
            return {"PASS_THROUGH"}
        if self._proc.returncode != 0:
            tail = (self._proc.stdout.read() or "").strip().splitlines()[-1:] or ["no output"]
            return self._end(context, {"ERROR"}, f"pip failed: {tail[0]}", {"CANCELLED"})
        torch_env.add_user_site()
        return self._end(context, {"INFO"}, f"PyTorch {torch_env.torch_version()} installed", {"FINISHED"})

    def _end(self, context, level, message, result):
        context.window_manager.event_timer_remove(self._timer)
        self.report(level, message)
        return result


class DualPosePreferences(bpy.types.AddonPreferences):
    bl_idname = paths.ROOT_PACKAGE

    device: bpy.props.EnumProperty(name="Compute device", items=_device_items,
                                   description="Where the model runs")

    def draw(self, context):
        layout = self.layout
        version = torch_env.torch_version()
        if version:
            layout.label(text=f"PyTorch {version} found", icon="CHECKMARK")
            layout.prop(self, "device")
        else:
            layout.label(text="PyTorch is missing: the model cannot run", icon="ERROR")
            layout.operator(DUALPOSE_OT_install_torch.bl_idname, icon="IMPORT")
            if not bpy.app.online_access:   # the button would refuse: say why now
                layout.label(text="Needs online access: Preferences > System > Network > Allow Online Access",
                             icon="INFO")


def preferences(context=None):
    context = context or bpy.context
    addon = context.preferences.addons.get(paths.ROOT_PACKAGE)
    return addon.preferences if addon else None


CLASSES = (DUALPOSE_OT_install_torch, DualPosePreferences)
