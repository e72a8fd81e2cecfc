"""The Live sub-panel of the DualPose tab: port bindings, settings, Start/Stop, status."""
import os
import textwrap
import time

import bpy

from ..core import torch_env


def _model_problem(settings):
    """(text, fix) when no usable model is set, else None."""
    if settings.direct:
        return ("No network: each sensor drives its own segment", "Untick it to run the model")
    if not settings.model:
        return ("The bundled model runs (trained on CMU data)", "Set a checkpoint to run your own")
    if not os.path.isfile(bpy.path.abspath(settings.model)):
        return ("Model file not found", "Pick an existing .pt checkpoint")
    return None


class DUALPOSE_PT_live(bpy.types.Panel):
    bl_label = "Live"
    bl_idname = "DUALPOSE_PT_live"
    bl_parent_id = "DUALPOSE_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DualPose"

    def draw(self, context):
        from ..core import loop
        from . import ops_live
        layout = self.layout
        if torch_env.torch_version() is None:
            layout.label(text="Live needs PyTorch, which is missing", icon="ERROR")
            layout.operator("dualpose.install_torch", icon="IMPORT")
            return
        obj = context.active_object
        if obj is None or obj.type != "ARMATURE":
            layout.label(text="Select the armature to drive", icon="INFO")
            return
        rig, settings = obj.dualpose, context.scene.dualpose_live
        lp = loop.current()
        running = lp is not None and lp.running
        if running:
            self._status(layout, lp)
            return
        if not rig.sensors:
            layout.label(text="No IMUs on this armature", icon="INFO")
            layout.operator("dualpose.place_imus", icon="EMPTY_ARROWS")
            return
        col = layout.column(align=True)
        col.prop(rig, "protocol")
        col.prop(rig, "baud")
        box = layout.box()
        hub = rig.protocol.startswith("hub")
        for s in rig.sensors:
            row = box.row(align=True)
            row.label(text=s.site.replace("_", " "))
            row.prop(s, "port", text="")
            if hub:
                row.prop(s, "sensor_id", text="id")
        row = layout.row(align=True)
        row.operator("dualpose.list_ports", icon="VIEWZOOM")
        for p in ops_live.found_ports()[:8]:
            layout.label(text=f"{p.device}  {p.vid_pid}  {p.description}"[:60])
        col = layout.column(align=True)
        col.prop(settings, "model")
        col.prop(settings, "direct")
        problem = _model_problem(settings)
        if problem:
            col.label(text=problem[0], icon="INFO")
            col.label(text=problem[1])
        col = layout.column(align=True)
        col.prop(settings, "ahead")
        col.prop(settings, "ghost")
        col.prop(settings, "root_motion", expand=True)
        col.prop(settings, "pose")
        col.prop(settings, "heading")
        col.prop(settings, "take")
        layout.label(text="Calibrated" if rig.calibrated else "Not calibrated: calibrate after Start",
                     icon="CHECKMARK" if rig.calibrated else "INFO")
        last = loop.last_stopped()
        if last is not None and last.fatal:
            for line in _wrap(last.fatal):
                layout.label(text=line)
        layout.operator("dualpose.live_start", icon="PLAY")

    def _status(self, layout, lp):
        s = lp.session
        now = time.monotonic()
        hold = s.hold_left(now)
        if hold is not None:
            phase, left = hold
            layout.label(text=f"{'Get into the pose' if phase != 'hold' else 'Hold still'}: {left:.1f} s",
                         icon="TIME")
        summary = s.summary(recent=True)
        layout.label(text=f"received {sum(summary['frames_received'].values())}, applied "
                          f"{summary['frames_applied']}, dropped {summary['frames_dropped']}")
        from ..core.session import ms_percentiles  # torch is loaded while a run is live
        lat, main = summary["latency_ms"], ms_percentiles(list(lp.main_ms)[-600:])   # the last 10 s
        layout.label(text=f"latency p50 {lat['p50']} ms, p99 {lat['p99']} ms")
        # What the viewport pays: the timer's own time on Blender's main thread (inference is on a worker).
        layout.label(text=f"main thread p99 {main['p99']} ms, inference p99 {summary['inference_ms']['p99']} ms")
        if s.stats.filled or s.stats.unfilled:
            layout.label(text=f"sensor gaps: {s.stats.filled} frames filled by prediction, "
                              f"{s.stats.unfilled} not filled", icon="MOD_TIME")
        layout.label(text="Calibrated" if s.calibrated else "Not calibrated",
                     icon="CHECKMARK" if s.calibrated else "ERROR")
        for _t, kind, text in list(s.messages)[-3:]:
            for line in _wrap(f"{kind}: {text}"):
                layout.label(text=line)
        row = layout.row(align=True)
        row.operator("dualpose.live_calibrate", icon="ARMATURE_DATA")
        row.operator("dualpose.live_calibrate", text="Yaw Reset", icon="ORIENTATION_GIMBAL").yaw_only = True
        layout.operator("dualpose.live_root_reset", icon="EMPTY_AXIS")
        row = layout.row(align=True)
        recording = s.recorder is not None
        row.operator("dualpose.live_record", text="End Recording" if recording else "Record",
                     icon="REC", depress=recording)
        row.operator("dualpose.live_stop", icon="PAUSE")


def _wrap(text, width=48):
    # Whole words only, as before: a port path or file name stays on one line.
    return textwrap.wrap(text, width, break_long_words=False, break_on_hyphens=False)


CLASSES = (DUALPOSE_PT_live,)
