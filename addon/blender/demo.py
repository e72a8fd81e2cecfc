"""The demo (the README's main job): a take streamed as WitMotion bytes over real
ptys drives the default avatar live through the bundled model; it is recorded,
30 predicted frames are baked at the end, and a render compares the prediction
with the ground truth side by side.
"""
import contextlib
import json
import math
import os
import pathlib
import sys
import tempfile
import time

import bpy
import torch
from mathutils import Vector

from ...model.base import fk
from ...model.base.constants import FUTURE, WINDOW
from ...model.base.dataset import ACC, GYRO, ROT
from ...model.root import translation
from ...model.synthesis import resample
from ...model.training import evaluate
from ..core import paths, portmap
from ..core.sim import emulate
from . import avatar, live, rig, rootkeys, sensors, sources
from .keying import Applier, key_pose, record_action

TAKE = "demo_take.pt"
PROTOCOL = "witmotion"
HOLD_S = 2.5


def bundled_take():
    return torch.load(paths.bundled(TAKE), weights_only=True)


def _readings(clip):
    imu = clip["imu"].to(torch.float64)
    t, n = imu.shape[:2]
    frames = emulate.sensor_readings(imu[..., ROT].reshape(t, n, 3, 3), imu[..., ACC], imu[..., GYRO])
    frames.insert(0, emulate.pose_readings(clip["sites"], "tpose"))
    return frames


def _stream_live(obj, clip, model_path, take_path, progress):
    from ..core.devices.emulator import Emulator
    sites = list(clip["sites"])
    readings = _readings(clip)
    emu = Emulator(readings, "witmotion", per_sensor_ports=True, rate=resample.RATE, hold_seconds=HOLD_S)
    ports = emu.open()
    predictor, _, name = live.predictor_for(sites, model_path)
    loop = live.make_loop(sites, portmap.bind(sites, ports, PROTOCOL), PROTOCOL, obj=obj,
                             predictor=predictor, take_path=take_path, model=name)
    loop.session.calibrate(None, "tpose", HOLD_S - 0.5)
    loop.open()
    emu.start()
    progress(f"streaming {len(readings) - 1} frames over {len(ports)} ptys ({PROTOCOL})")
    try:
        summary = loop.run_headless(HOLD_S + len(readings) / resample.RATE + 0.5)
    finally:
        emu.stop()
    return loop, summary


def _key_truth(obj, clip, first_frame, start):
    """The clip's own motion on ``obj``: its rotations and its root path (metres), the path
    anchored so that the truth's pelvis is at ``start`` (world) where the live take began."""
    applier = Applier(obj)
    action = bpy.data.actions.new("Ground truth")
    (obj.animation_data or obj.animation_data_create()).action = action
    frames = [first_frame + i for i in range(clip["rotations"].shape[0])]
    key_pose(obj, action, applier, clip["rotations"].to(torch.float64), frames)
    rootkeys.key_path(obj, action, applier, clip["root"][:, :3, 3].double(), start, frames)
    return action


def _pelvis(obj):
    """The pelvis head in the world as Blender evaluates it now."""
    return obj.matrix_world @ obj.pose.bones[rig.joint_map(obj)["pelvis"]].head


def _pelvis_paths(objs, frames):
    """World pelvis positions [T, 3] of each obj over scene frames, in one pass of frame changes."""
    scene, out = bpy.context.scene, [[] for _ in objs]
    for f in frames:
        scene.frame_set(f)
        for path, obj in zip(out, objs, strict=True):
            path.append(tuple(_pelvis(obj)))
    return [torch.tensor(path, dtype=torch.float64) for path in out]


def _trail(name, points, color):
    """A tube on the floor along points [T, 3] (x, y used)."""
    curve = bpy.data.curves.new(name, "CURVE")
    curve.dimensions, curve.bevel_depth = "3D", 0.025
    spline = curve.splines.new("POLY")
    spline.points.add(len(points) - 1)
    spline.points.foreach_set("co", [c for p in points.tolist() for c in (p[0], p[1], 0.03, 1.0)])
    obj = bpy.data.objects.new(name, curve)
    obj.color = color
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _forecast(model, imu, rotations):
    """The 30 frames predicted from the last 50 streamed frames as ``bake`` keys them (planted
    feet locked, root path [31, 3] fused from now), and their mm error against the truth."""
    with torch.inference_mode():
        local, contact, vel, source = translation.root_outputs(model, imu[-WINDOW:].unsqueeze(0))
    path, shown = rootkeys.future_path(local[0], contact[0], vel[0], torch.zeros(3), source)
    pred = fk.canonical_fk(shown[1:])[0]
    true = fk.canonical_fk(rotations.double())[0]
    return shown[1:], path, float((pred - true).norm(dim=-1).mean()) * 1000


def _render(png, avatar_obj, truth_obj, frame, paths):
    """The last frame, from above and to the side, with both pelvis paths on the floor
    (``paths``: (estimated, true) [T, 3] world) so the travel shows against the truth."""
    scene = bpy.context.scene
    blue, grey = (0.2, 0.5, 0.9, 1), (0.85, 0.85, 0.85, 1)
    for name, pts, color in (("Estimated root path", paths[0], blue), ("True root path", paths[1], grey)):
        _trail(name, pts, color)
    scene.frame_set(frame)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.render.resolution_x, scene.render.resolution_y = 1280, 720
    scene.render.image_settings.file_format = "PNG"
    for obj, color in ((avatar_obj, blue), (truth_obj, grey)):
        for child in obj.children:
            child.color = color
    allp = torch.cat(paths)
    centre = Vector(((allp[:, :2].amin(0) + allp[:, :2].amax(0)) / 2).tolist() + [0.0])
    bpy.ops.mesh.primitive_plane_add(size=40, location=centre)
    bpy.context.active_object.color = (0.35, 0.35, 0.35, 1)
    for text, path in (("prediction", paths[0]), ("ground truth", paths[1])):
        curve = bpy.data.curves.new(text, "FONT")
        # On the floor just past the start of its own path, reading away from it (the text's
        # +X is the world's +Y, the screen's right): no figure stands in front of it there.
        start, end = Vector(path[0].tolist()), Vector(path[-1].tolist())
        away = 1.0 if start.y >= end.y else -1.0
        curve.body, curve.align_x, curve.size, curve.extrude = text, "LEFT" if away > 0 else "RIGHT", 0.3, 0.02
        label = bpy.data.objects.new(f"Label {text}", curve)
        label.location = Vector((start.x, start.y + 0.3 * away, 0.05))
        label.rotation_euler = (math.radians(62), 0, math.pi / 2)   # facing the camera
        label.color = (0.95, 0.95, 0.95, 1)
        scene.collection.objects.link(label)
    cam = bpy.data.objects.new("Demo camera", bpy.data.cameras.new("Demo camera"))
    scene.collection.objects.link(cam)
    span = float((allp[:, :2].amax(0) - allp[:, :2].amin(0)).max())
    cam.location = Vector((centre.x + 3.0 + 1.6 * span, centre.y, 2.0 + 1.0 * span))
    cam.rotation_euler = (math.radians(62), 0, math.pi / 2)   # from +X, looking down across the paths
    scene.camera = cam
    scene.render.filepath = str(png)
    with _without_egl_noise():
        bpy.ops.render.render(write_still=True)


# Headless bpy probes an EGL configuration the machine lacks before the render that works; it
# prints this to the process's stderr (C code, so sys.stderr cannot catch it).
EGL_NOISE = "EGL Error (0x3009): EGL_BAD_MATCH"


@contextlib.contextmanager
def _without_egl_noise():
    """The render's own stderr, less that known harmless line, passed on after it."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile("w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            rest = [line for line in tmp.read().decode(errors="replace").splitlines(keepends=True)
                    if not line.startswith(EGL_NOISE)]
            sys.stderr.write("".join(rest))
            sys.stderr.flush()


def run(out_dir, bvh=None, model_path=None, progress=print):
    out = pathlib.Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    model_path = str(sources.resolve(model_path))
    model = sources.load_model(model_path)
    clip = sources.clip_from_bvh(bvh, recipe=model.synthesis) if bvh else bundled_take()
    stream = {k: clip[k][:-FUTURE] for k in ("imu", "rotations")}   # the last 30 frames are the truth
    stream["sites"] = clip["sites"]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = int(resample.RATE)
    progress("building the default avatar and placing six virtual IMUs")
    person = avatar.build_avatar("DualPose Avatar")
    sensors.place(person, 6)
    truth = avatar.build_avatar("Ground truth")
    truth.location.x = 1.2
    t0 = time.perf_counter()
    loop, live = _stream_live(person, stream, model_path, out / "demo.take", progress)
    action = record_action(person, loop.take, name="Demo live take", start_frame=1)
    last = int(action.frame_range[1])
    progress(f"recorded {loop.take['posed'].sum().item()} live frames into '{action.name}'; baking 30 predicted")
    received = loop.take["imu"][loop.take["posed"]]
    local, future, bake_mm = _forecast(model, received, clip["rotations"][-FUTURE:])
    applier = Applier(person)
    frames = [last + i + 1 for i in range(FUTURE)]
    key_pose(person, action, applier, local, frames)
    anchor = _pelvis_paths([person], [last])[0][0]   # the forecast's root goes on from the live take's
    rootkeys.key_path(person, action, applier, future, anchor, frames, skip=1)
    streamed = stream["imu"].shape[0]
    first = last - streamed + 1
    start = _pelvis_paths([person], [1])[0][0] + torch.tensor([1.2, 0.0, 0.0], dtype=torch.float64)   # beside it
    _key_truth(truth, clip, first_frame=first, start=start)
    scene.frame_start, scene.frame_end = max(1, first), frames[-1]
    shown = list(range(max(1, first), last + 1))
    est_path, true_path = _pelvis_paths([person, truth], shown)
    offset = true_path[0] - est_path[0]
    travel = {"estimated_m": round(float((est_path[-1, :2] - est_path[0, :2]).norm()), 2),
              "true_m": round(float((true_path[-1, :2] - true_path[0, :2]).norm()), 2),
              "end_error_m": round(float((est_path[-1, :2] + offset[:2] - true_path[-1, :2]).norm()), 2)}
    est_f, true_f = _pelvis_paths([person, truth], [frames[-1]])   # the baked forecast's end, 0.5 s on
    step, true_step = (est_f[0] - est_path[-1])[:2], (true_f[0] - true_path[-1])[:2]
    travel |= {"forecast_m": round(float(step.norm()), 2),
               "forecast_error_m": round(float((step - true_step).norm()), 2)}
    report = evaluate.evaluate(model, [clip], runs=20, groups=False)
    blend = out / "demo.blend"
    png = out / "demo.png"
    progress("rendering prediction (blue) against ground truth (grey)")
    _render(png, person, truth, last, (est_path, true_path))
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    summary = {"frames": int(loop.take["posed"].sum()), "reconstruction_mm": round(report["reconstruction_mm"], 1),
               "prediction_mm": round(report["prediction_mm"], 1), "baked_prediction_mm": round(bake_mm, 1),
               "latency_ms": live["latency_ms"], "main_thread_ms": live["main_thread_ms"],
               "inference_ms": live["inference_ms"], "frame_ms": round(1000 / resample.RATE, 3),
               "latency_p99_frames": None if live["latency_ms"]["p99"] is None
               else round(live["latency_ms"]["p99"] * resample.RATE / 1000, 3),
               "frames_dropped": live["frames_dropped"], "late": live["late"], "root_travel": travel,
               "calibrated": live["calibrated"], "blend": str(blend), "png": str(png),
               "seconds": round(time.perf_counter() - t0, 1), "source": clip["source"].get("file")}
    (out / "demo.json").write_text(json.dumps(summary, indent=2))
    return summary
