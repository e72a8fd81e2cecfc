"""Bake predicted future frames (or a reconstructed range) as keyframes.

The IMU window comes from the armature's own action through its virtual IMUs.
Prediction steps are 60 Hz; they land on scene frames by time. The root bone's
location follows the pelvis at constant velocity (the network predicts
rotations, not translation).
"""
import time

import bpy
import torch

from ...model.base import accfilter
from ...model.base.constants import FUTURE, WINDOW
from ...model.base.errors import DualPoseError
from ...model.base.rotations import matrix_from_sixd
from ...model.root import translation
from ...model.synthesis import resample
from . import animdata, rig, rootkeys, sensors, synth
from .animdata import BAKE_MODES as MODES
from .keying import Applier, key_pose


def check_writable(obj):
    action = animdata.action_of(obj)
    if obj.library or obj.override_library or (action is not None and (action.library or action.override_library)):
        raise DualPoseError(f"'{obj.name}' is linked from a library (or a library override): make it local "
                            "(Object > Relations > Make Local) before baking")


def imu_frame(clip, start, k):
    """The scene frame of IMU sample ``k`` of a clip sampled from scene frame ``start``: synthesis
    dropped ``dropped_frames`` source frames (a reference pose), resampled to 60 Hz (``step`` scene
    frames apart) and lost the first 60 Hz frame to the finite differences."""
    step = clip["source"]["fps"] / resample.RATE
    return start + clip["dropped_frames"] + step * (k + 1)


def imu_index(clip, frame, start):
    """Index of the IMU sample at scene frame `frame` (clip sampled from frame `start`)."""
    step = clip["source"]["fps"] / resample.RATE
    return int(round((frame - start - clip["dropped_frames"]) / step)) - 1, step


def history(obj, action, frame, binding=None, recipe=None):
    """The IMU clip of the frames just before `frame`: enough for one window, no more."""
    fps = obj.users_scene[0].render.fps / obj.users_scene[0].render.fps_base
    step = fps / resample.RATE
    first, last = rig.frame_range(obj, action)[0], rig.frame_range(obj, action)[-1]
    if not first <= frame <= last:
        raise DualPoseError(f"frame {frame} is outside the action ({first}..{last}): bake inside it")
    lo = max(first, int(frame - step * (WINDOW + 2)) - 1)
    # One 60 Hz sample past the frame's own, so that its finite differences exist.
    clip = synth.synthesize(obj, action=action, frames=range(lo, int(frame + step) + 2),
                            drop_leading=None if lo == first else 0, binding=binding, recipe=recipe)
    return clip, lo


def _window(clip, index, acc_lowpass=0.0):
    """The IMU window [1, S, N, F] ending at ``index`` as the network sees it (the input filter run
    from the clip's start), or why there is none."""
    if index < WINDOW - 1:
        need = WINDOW
        raise DualPoseError(f"frame has only {max(index + 1, 0)} IMU frames of history; the model needs {need} "
                            f"(about {need / resample.RATE:.2f} s): bake at a later frame")
    if index >= clip["imu"].shape[0]:
        raise DualPoseError("the frame has no IMU sample after it (the IMU needs the next frame too): "
                            "bake at an earlier frame")
    return accfilter.inputs(clip["imu"][:index + 1], acc_lowpass)[-WINDOW:].unsqueeze(0)


def predict(model, clip, index):
    """Local rotations [31, J, 3, 3] of the window ending at ``index`` (0: now, 1..30: future)."""
    with torch.inference_mode():
        local = matrix_from_sixd(model(_window(clip, index, model.acc_lowpass))[0]).double()
    check_finite(local)
    return local


def predict_with_root(model, clip, index):
    """``predict`` with the planted feet locked (model/root/footlock.py), the fused root path [31, 3]
    from the same network pass, and its source."""
    with torch.inference_mode():
        local, contact, vel, source = translation.root_outputs(model, _window(clip, index, model.acc_lowpass))
    check_finite(local)
    path, shown = rootkeys.future_path(local[0], contact[0], vel[0], clip["root"][index, :3, 3], source)
    return shown, path, source


def check_finite(local):
    """No key is ever written from a non-finite pose (a diverged model, NaN IMU)."""
    if not bool(torch.isfinite(local).all()):
        raise DualPoseError("the model predicts NaN/inf poses (a diverged or damaged checkpoint, or bad IMU "
                            "data): nothing keyed; retrain the model or check the input")


SOURCE_KEY = "dualpose_source"   # on a baked action: the name of the action it was baked from
SUFFIX = " predicted"


def use_source_action(obj, mode):
    """For new-action, the action a bake reads: a bake left its predicted action active, and a
    second bake of the same file would read the prediction ("clip predicted predicted"). The
    action it was baked from is made active again, the earlier bake kept (a fake user: it had no
    other); insert/replace key the active action as asked."""
    ad = obj.animation_data
    action = ad.action if ad else None
    if mode != "new-action" or action is None:
        return action
    source = bpy.data.actions.get(action.get(SOURCE_KEY, ""))
    if source is None and action.name.endswith(SUFFIX):   # baked before the mark was kept
        source = bpy.data.actions.get(action.name[:-len(SUFFIX)])
    if source is not None and source != action:
        action.use_fake_user = True   # the earlier bake stays in the saved file beside the new one
        ad.action = source
        if ad.action_slot is None and source.slots:
            ad.action_slot = source.slots[0]
    return ad.action


def _target_action(obj, mode, frame=None):
    """The action to key: the user's (insert/replace), or a copy of it holding the history up to
    `frame` and no key after it (new-action: a prediction never contains the real future).
    The user's action keeps a fake user, so it stays in the saved file, untouched."""
    ad = obj.animation_data or obj.animation_data_create()
    action = ad.action
    if mode == "new-action" or action is None:   # history up to F, then the prediction
        new = action.copy() if action is not None else bpy.data.actions.new(f"{obj.name} baked")
        new.name = f"{action.name if action else obj.name}{SUFFIX}"
        if action is not None:
            new[SOURCE_KEY] = action.name
        slot = ad.action_slot
        if action is not None:
            action.use_fake_user = True
        ad.action = new
        if slot is not None and new.slots and ad.action_slot is None:
            ad.action_slot = new.slots[0]
        if action is not None and frame is not None:
            for fc in animdata.fcurves(obj, new):
                animdata.hold_after(fc, frame)
        return new
    return action


def bake(obj, model, frame, count=30, mode="new-action", interpolation="LINEAR"):
    """Predict `count` frames after `frame` and key them. Returns the JSON summary."""
    rig.require_armature(obj)
    check_writable(obj)
    if mode not in MODES:
        raise DualPoseError(f"--mode must be one of {', '.join(MODES)}")
    if not 1 <= count <= FUTURE:
        raise DualPoseError(f"--frames must be 1..{FUTURE}, not {count}")
    if not obj.dualpose.sensors:
        sensors.place(obj, len(model.sites))
    source = use_source_action(obj, mode)
    rig.check_action(obj, source)
    t0 = time.perf_counter()
    applier = Applier(obj)   # its binding serves the IMU history too
    clip, start = history(obj, source, frame, applier.binding, model.synthesis)
    if clip["sites"] != model.sites:
        raise DualPoseError(f"the armature's IMUs {clip['sites']} differ from the model's {model.sites}: "
                            f"place a {len(model.sites)}-sensor layout")
    index, step = imu_index(clip, frame, start)
    local, path, root_source = predict_with_root(model, clip, index)   # pose and root, one pass
    local = local[1:count + 1]
    t1 = time.perf_counter()
    action = _target_action(obj, mode, frame)
    frames = [frame + step * (i + 1) for i in range(count)]
    channels = key_pose(obj, action, applier, local, frames, None, interpolation,
                          replace_after=frame if mode != "insert" else None)
    anchor = path[0] / rig.unit_scale(obj)
    channels += rootkeys.key_path(obj, action, applier, path[:count + 1], anchor, frames, interpolation, skip=1)[0]
    t2 = time.perf_counter()
    return {"frames_baked": count, "bones": len(applier.pose_bones), "channels": channels, "action": action.name,
            "source_action": source.name, "first_frame": frames[0], "last_frame": frames[-1],
            "root_motion": root_source,
            "ms": {"inference": round((t1 - t0) * 1e3, 2), "writing": round((t2 - t1) * 1e3, 2)}}


def reconstruct(obj, model, take_imu, start_frame=1, mode="new-action", interpolation="LINEAR", step=1.0,
                anchor=None):
    """Bake range: the current-frame pose of every window of a take [T, N, 15] (frames 50..T),
    and the fused root path from ``anchor`` (world, scene units; default: the rig's rest pelvis)."""
    rig.require_armature(obj)
    check_writable(obj)
    if take_imu.shape[0] < WINDOW:
        raise DualPoseError(f"the take has {take_imu.shape[0]} frames; reconstruction needs at least {WINDOW}")
    windows = accfilter.inputs(take_imu, model.acc_lowpass).unfold(0, WINDOW, 1).permute(0, 3, 1, 2)
    local, path, root_source = rootkeys.range_outputs(model, windows)
    check_finite(local)
    applier = Applier(obj)
    action = _target_action(obj, mode)
    frames = [start_frame + step * (WINDOW - 1 + i) for i in range(local.shape[0])]
    key_pose(obj, action, applier, local, frames, None, interpolation)
    if anchor is None:
        anchor = rootkeys.RootKeys(obj, applier).rest_pelvis
    _, root_mode = rootkeys.key_path(obj, action, applier, path, anchor, frames, interpolation)
    return {"frames_baked": len(frames), "bones": len(applier.pose_bones), "action": action.name,
            "first_frame": frames[0], "last_frame": frames[-1], "root_motion": root_source, "root_keys": root_mode}


def reconstruct_range(obj, model, take_path=None, mode="new-action", interpolation="LINEAR"):
    """Bake range from a recorded take, or from the IMU of the armature's own action."""
    if take_path:
        from ..core import take as takefile
        take = takefile.load(take_path)
        if list(take["sites"]) != model.sites:
            raise DualPoseError(f"the take's sensors {take['sites']} differ from the model's {model.sites}")
        return reconstruct(obj, model, take["imu"].float(), start_frame=obj.users_scene[0].frame_current)
    source = use_source_action(obj, mode)
    rig.check_action(obj, source)
    clip = synth.synthesize(obj, action=source, recipe=model.synthesis)
    step = clip["source"]["fps"] / resample.RATE
    start = imu_frame(clip, rig.frame_range(obj, source)[0], 0)   # the scene frame of IMU sample 0
    first = clip["root"][WINDOW - 1, :3, 3].double() / rig.unit_scale(obj)   # the action's own pelvis there
    summary = reconstruct(obj, model, clip["imu"], start, mode, interpolation, step, anchor=first)
    return dict(summary, source_action=source.name)


def predicted_joints(obj, model, frame):
    """World positions [31, J, 3] of the current and predicted canonical joints, for a preview."""
    from ...model.base import fk
    clip, start = history(obj, animdata.action_of(obj), frame, recipe=model.synthesis)
    index, _ = imu_index(clip, frame, start)
    pos, _ = fk.canonical_fk(predict(model, clip, index))
    return pos + clip["root"][index, :3, 3].double()


def _motion_path(name, points, collection):
    curve = bpy.data.curves.get(name) or bpy.data.curves.new(name, "CURVE")
    curve.dimensions = "3D"
    curve.splines.clear()
    for track in points:
        spline = curve.splines.new("POLY")
        spline.points.add(len(track) - 1)
        spline.points.foreach_set("co", [c for p in track for c in (*p, 1.0)])
    obj = bpy.data.objects.get(name) or bpy.data.objects.new(name, curve)
    if obj.name not in collection.objects:
        collection.objects.link(obj)
    return obj


def show_prediction(obj, model, frame, joints=("head", "left_wrist", "right_wrist", "left_ankle", "right_ankle")):
    """A motion path of the predicted end effectors before baking (a curve object, not keys)."""
    from ...model.base import skeleton
    pos = predicted_joints(obj, model, frame)
    tracks = [pos[:, skeleton.INDEX[j]].tolist() for j in joints]
    return _motion_path(f"{obj.name} prediction", tracks, obj.users_collection[0])
