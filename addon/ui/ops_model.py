"""Operators for the model: Train (a child process), Show Prediction and Bake."""
import bpy

from ...model.base.errors import DualPoseError
from .ops_sensors import fail as _fail


def settings(context):
    return context.scene.dualpose


class DUALPOSE_OT_train(bpy.types.Operator):
    """Train a network on the clips in Data, in a separate process (Esc cancels)"""
    bl_idname = "dualpose.train"
    bl_label = "Train Model"

    _job = None
    _timer = None

    def execute(self, context):
        from ..core.train_job import TrainJob
        s = settings(context)
        if not s.data_dir:
            return _fail(self, DualPoseError("set Data to a folder of clips (Synthesize IMU writes them)"))
        out = bpy.path.abspath(s.model_out)
        argv = ["--data", bpy.path.abspath(s.data_dir), "--arch", s.arch, "--layers", s.layers,
                "--out", out, "--epochs", str(s.epochs)]
        self._job = TrainJob(argv)
        self._timer = context.window_manager.event_timer_add(0.5, window=context.window)
        context.window_manager.modal_handler_add(self)
        context.window_manager.progress_begin(0, 100)
        s.status = "starting"
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        s = settings(context)
        if event.type == "ESC":
            self._job.cancel()
            return self._end(context, {"WARNING"}, "Training cancelled", {"CANCELLED"})
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        last, done = self._job.poll()
        if last and "epoch" in last:
            total = s.epochs * max(last["steps"], 1)
            s.progress = 100.0 * (last["epoch"] * last["steps"] + last["step"]) / total
            val = f", val {last['val'] ** 0.5 * 1000:.0f} mm" if last.get("val") is not None else ""
            s.status = f"epoch {last['epoch'] + 1}: train {last['train'] ** 0.5 * 1000:.0f} mm{val}"
            context.window_manager.progress_update(s.progress)
        if done:
            if self._job.proc.returncode != 0:
                return self._end(context, {"ERROR"}, self._job.error(), {"CANCELLED"})
            s.model = s.model_out
            return self._end(context, {"INFO"}, f"Model saved to {s.model_out}", {"FINISHED"})
        return {"PASS_THROUGH"}

    def _end(self, context, level, message, result):
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        settings(context).status = message
        self.report(level, message)
        return result


class _PredictOperator:
    """Shared by the operators that run the model on the active armature's action."""
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and obj.animation_data is not None

    def execute(self, context):
        from ..blender import sensors, sources
        s = settings(context)
        wm = context.window_manager
        wm.progress_begin(0, 2)
        try:
            sensors.sync_offsets(context.active_object)   # the user may have moved an Empty
            model = sources.load_model(bpy.path.abspath(s.model) if s.model else None)
            wm.progress_update(1)
            message = self.run(context, model, s)
        except (DualPoseError, ValueError) as exc:
            return _fail(self, exc)
        finally:
            wm.progress_end()
        if message:
            self.report({"INFO"}, message)
        return {"FINISHED"}


class DUALPOSE_OT_show_prediction(_PredictOperator, bpy.types.Operator):
    """Draw the predicted paths of head, wrists and ankles after the current frame (nothing is keyed)"""
    bl_idname = "dualpose.show_prediction"
    bl_label = "Show Prediction"

    def run(self, context, model, s):
        from ..blender import bake
        bake.show_prediction(context.active_object, model, context.scene.frame_current)


class DUALPOSE_OT_bake(_PredictOperator, bpy.types.Operator):
    """Predict the frames after the current one and key them (undoable)"""
    bl_idname = "dualpose.bake"
    bl_label = "Bake Predicted Frames"

    def run(self, context, model, s):
        from ..blender import bake
        summary = bake.bake(context.active_object, model, context.scene.frame_current, s.frames, s.mode,
                            s.interpolation)
        return f"Baked {summary['frames_baked']} frames into '{summary['action']}'"


CLASSES = (DUALPOSE_OT_train, DUALPOSE_OT_show_prediction, DUALPOSE_OT_bake)

