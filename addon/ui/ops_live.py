"""Live-mode operators: thin, they build with live.py and drive loop.py.

Start is modal only to catch ESC and refresh the panel; the pose work runs in the loop's
bpy.app.timers callback. Nothing here imports torch at module level (the panel must work,
and say why, without it).
"""
import time

import bpy

from ...model.base.errors import DualPoseError

_found_ports = []  # the last List Ports result, for the panel


def found_ports():
    return _found_ports


def _fail(op, exc):
    op.report({"ERROR"}, str(exc))
    return {"CANCELLED"}


def site_bindings(obj):
    """(sites, ports, hub ids) from the armature's placed sensors, in layout order."""
    from ...model.base import skeleton
    from ..core import protocols
    rig = obj.dualpose
    by_site = {s.site: s for s in rig.sensors}
    if not by_site:
        raise DualPoseError(f"'{obj.name}' has no IMUs: place them first (DualPose > Place IMUs)")
    order = [s for s in skeleton.layout(int(rig.layout)) if s in by_site]
    sites = order + [s for s in by_site if s not in order]
    ports = [by_site[s].port.strip() for s in sites]
    if not protocols.get(rig.protocol).per_port:  # one hub port carries them all
        first = next((p for p in ports if p), "")
        ports = [p or first for p in ports]
    missing = [s for s, p in zip(sites, ports, strict=True) if not p]
    if missing:
        raise DualPoseError(f"no port bound to {', '.join(missing)}: set each sensor's port in the Live panel "
                            "(List Ports shows what is plugged in)")
    return sites, ports, [by_site[s].sensor_id for s in sites]


def _armature(context):
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        raise DualPoseError("select the armature to drive")
    return obj


def _running():
    from ..core import loop
    lp = loop.current()
    return lp if lp is not None and lp.running else None


def take_path(setting):
    """Where a take goes: the setting, or (a relative path in an unsaved file) the user folder."""
    import pathlib

    from ..core import paths
    if setting.startswith("//") and not bpy.data.filepath or not setting:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        return str(paths.user_dir("takes") / f"live-{stamp}.take")
    return str(pathlib.Path(bpy.path.abspath(setting)))


def finish_recording(lp, take=None):
    """Bakes a finished take into a new action on the driven armature; returns the action or None."""
    from ..blender.keying import record_action
    if take is None:
        recorder = lp.swap_recorder(None)
        take = recorder.close() if recorder is not None else None
    if take is None or lp.applier is None or not bool(take["posed"].any()):
        return None
    return record_action(lp.applier.obj, take)


class DUALPOSE_OT_live_start(bpy.types.Operator):
    """Open the bound serial ports and drive the active armature live (ESC stops)"""
    bl_idname = "dualpose.live_start"
    bl_label = "Start Live"

    _redraw = None

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and _running() is None

    def execute(self, context):
        from ..core import torch_env
        from ..core.devices.ports import DeviceError
        try:
            torch_env.require_torch()
            from ..blender import live
            from ..core import portmap
            obj = _armature(context)
            from ..blender import sensors
            sensors.sync_offsets(obj)   # the user may have moved an Empty
            settings = context.scene.dualpose_live
            sites, ports, ids = site_bindings(obj)
            bound = portmap.bind(sites, ports, obj.dualpose.protocol, ids)
            model = bpy.path.abspath(settings.model) if settings.model else None  # None: the bundled one
            predictor, what, name = live.predictor_for(sites, model, direct=settings.direct)
            lp = live.make_loop(sites, bound, obj.dualpose.protocol, obj=obj, baud=obj.dualpose.baud,
                                   predictor=predictor, calibration=live.stored_calibration(obj, sites),
                                   ahead=settings.ahead, ghost=settings.ghost, model=name)
            lp.session.root_motion.set_mode(settings.root_motion)
            lp.start(bpy.app.timers)
        except (DualPoseError, ValueError, DeviceError) as exc:
            return _fail(self, exc)
        self._stored = lp.session.calibration
        wm = context.window_manager
        self._redraw = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        self.report({"INFO"}, f"Live: {len(sites)} sensors, {what}. ESC stops.")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        from ..blender import live
        from ..core import loop
        lp = loop.current()
        if lp is None or not lp.running:
            return self._end(context, None)
        if event.type == "ESC" and event.value == "PRESS":
            return self._end(context, lp)
        if event.type == "TIMER":
            if lp.session.calibration is not self._stored and lp.applier is not None:
                self._stored = lp.session.calibration
                live.store_calibration(lp.applier.obj, lp.session.sites, lp.session.calibration)
            for area in context.screen.areas if context.screen else ():
                if area.type == "VIEW_3D":
                    area.tag_redraw()
        return {"PASS_THROUGH"}

    def _end(self, context, lp):
        context.window_manager.event_timer_remove(self._redraw)
        if lp is not None:
            message = stop_live(lp)
            self.report({"INFO"}, message)
        else:
            from ..core import loop
            last = loop.last_stopped()
            if last is not None and last.fatal:
                self.report({"ERROR"}, last.fatal)
        return {"FINISHED"}


def stop_live(lp):
    """Stops a loop; bakes a recording; removes the ghost. Returns a one-line summary."""
    from ..blender import live
    recording = lp.session.recorder is not None
    summary = lp.stop()
    action = finish_recording(lp, lp.take) if recording else None
    if lp.applier is not None:
        live.remove_ghost(lp.applier.obj)
    lat = summary["latency_ms"]
    text = (f"Live stopped: {summary['frames_applied']} frames, {summary['frames_dropped']} dropped, "
            f"latency p99 {lat['p99']} ms")
    return text + (f"; recorded '{action.name}'" if action is not None else "")


class _WhileLive:
    """Mix-in for the operators that act on a running live loop: available only then."""

    @classmethod
    def poll(cls, context):
        return _running() is not None


class DUALPOSE_OT_live_stop(_WhileLive, bpy.types.Operator):
    """Stop live mode (a running recording becomes a new action)"""
    bl_idname = "dualpose.live_stop"
    bl_label = "Stop Live"

    def execute(self, context):
        self.report({"INFO"}, stop_live(_running()))
        return {"FINISHED"}


class DUALPOSE_OT_live_root_reset(_WhileLive, bpy.types.Operator):
    """Put the avatar's root back on the origin (calibrating does too)"""
    bl_idname = "dualpose.live_root_reset"
    bl_label = "Reset to Origin"

    def execute(self, context):
        _running().session.root_motion.reset()
        return {"FINISHED"}


class DUALPOSE_OT_live_calibrate(_WhileLive, bpy.types.Operator):
    """Calibrate: after the countdown, hold the T-pose (or N-pose) still"""
    bl_idname = "dualpose.live_calibrate"
    bl_label = "Calibrate"

    yaw_only: bpy.props.BoolProperty(name="Yaw reset", default=False,
                                     description="Only re-align each sensor's heading (drift), keep the mounts")

    def execute(self, context):
        s = context.scene.dualpose_live
        lp = _running()
        try:
            with lp.locked():  # the inference worker steps the session between timer calls
                if self.yaw_only:
                    lp.session.calibrate(time.monotonic(), s.pose, 0.5, s.countdown, yaw_only=True)
                else:
                    lp.session.calibrate(time.monotonic(), s.pose, s.hold, s.countdown, s.heading)
        except ValueError as exc:
            return _fail(self, exc)
        what = "face forward in the" if self.yaw_only else "hold the"
        self.report({"INFO"}, f"In {s.countdown:.0f} s {what} {s.pose}")
        return {"FINISHED"}


class DUALPOSE_OT_live_record(_WhileLive, bpy.types.Operator):
    """Start recording the raw take; press again (or Stop) to end it and bake a new action"""
    bl_idname = "dualpose.live_record"
    bl_label = "Record"

    def execute(self, context):
        from ..core.take import TakeWriter
        lp = _running()
        if lp.session.recorder is None:
            path = take_path(context.scene.dualpose_live.take)
            try:
                lp.swap_recorder(TakeWriter(path, lp.session.sites, lp.protocol.name))
            except OSError as exc:
                return _fail(self, DualPoseError(f"cannot write the take {path}: {exc}"))
            self.report({"INFO"}, f"Recording to {path}")
            return {"FINISHED"}
        try:
            action = finish_recording(lp)
        except (OSError, ValueError) as exc:
            return _fail(self, exc)
        self.report({"INFO"}, f"Recorded '{action.name}'" if action else "Nothing was shown: no action made")
        return {"FINISHED"}


class DUALPOSE_OT_list_ports(bpy.types.Operator):
    """List the serial ports on this computer"""
    bl_idname = "dualpose.list_ports"
    bl_label = "List Ports"

    def execute(self, context):
        from ..core.devices.ports import list_ports
        _found_ports[:] = list_ports()
        if not _found_ports:
            self.report({"WARNING"}, "No serial ports found: plug the sensors in (Linux: check the dialout group)")
        else:
            self.report({"INFO"}, ", ".join(p.device for p in _found_ports))
        return {"FINISHED"}


CLASSES = (DUALPOSE_OT_live_start, DUALPOSE_OT_live_stop, DUALPOSE_OT_live_calibrate, DUALPOSE_OT_live_record,
           DUALPOSE_OT_list_ports, DUALPOSE_OT_live_root_reset)
