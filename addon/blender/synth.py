"""Synthesizing a training clip from an armature's action (glue over model/)."""
import time

from ...model.synthesis import imu, synthesis
from . import animdata, mocap, rig, sampling, sensors
from .binding import Binding


def synthesize(obj, action=None, fps=None, method="auto", progress=None, source=None, frames=None,
               drop_leading=None, binding=None, recipe=None):
    """A clip dict (see docs/dataset.md) for the armature's action.

    method: "fast" (F-curves + torch FK), "blender" (depsgraph), or "auto"
    (fast unless constraints, drivers or NLA need Blender's evaluation).
    frames: the scene frames to sample (default: the action's range).
    recipe: the IMU recipe (model/synthesis/imu.py), recorded in the clip's source.
    """
    rig.require_armature(obj)
    rig.check_scale(obj)
    action = action or animdata.action_of(obj)
    rig.check_action(obj, action)
    binding = binding or Binding(obj)
    sites, sensor_bones, offsets = sensors.sensor_table(obj)
    joint_bones = [b for b in binding.bones if b]
    names = list(dict.fromkeys(sensor_bones + joint_bones))
    frames = list(frames) if frames is not None else rig.frame_range(obj, action)
    fps = fps or obj.users_scene[0].render.fps / obj.users_scene[0].render.fps_base
    if method == "auto":
        method = "blender" if rig.has_constraints_or_drivers(obj) or animdata.action_of(obj) != action else "fast"
    t0 = time.perf_counter()
    if method == "fast":
        world = sampling.sample_fast(obj, action, names, frames)
    else:
        world = _with_action(obj, action, lambda: sampling.sample_blender(obj, names, frames, progress))
    sample_s = time.perf_counter() - t0
    index = {n: i for i, n in enumerate(names)}
    joint_idx = [index[b] if b else index[joint_bones[0]] for b in binding.bones]
    clip = synthesis.synthesize(world, fps, [index[b] for b in sensor_bones], offsets, joint_idx,
                                binding.mapped, binding.rest_rot, binding.rest_head, drop_leading, recipe)
    binding.check(clip["rotations"], clip["joints"])
    clip.update(sites=sites, source=dict(source or {}, rig=obj.name, action=action.name, fps=float(fps),
                                         method=method, frames=len(frames),
                                         synthesis=dict(recipe or imu.RECIPE)))
    if "dualpose_unit" in obj:   # the file unit an import chose (blender/mocap.py)
        clip["source"]["unit"] = obj["dualpose_unit"]
    if obj.get(mocap.ROOT_MOTION) is False:   # a file whose root never moves (motion in place)
        clip["source"]["root_motion"] = False
    clip["sample_seconds"] = sample_s
    return clip


def _with_action(obj, action, fn):
    ad = obj.animation_data or obj.animation_data_create()
    old = ad.action
    if old != action:
        ad.action = action
    try:
        return fn()
    finally:
        if old != action:
            ad.action = old


# One clip per rig family, read from the shared mocap: the synthesis a checkpoint was trained
# on is pinned by their IMU statistics (checkpoint meta "synthesis_reference").
REFERENCE_CLIPS = ("cmu_cgspeed_mb/02_01.bvh", "cmu_iclone_cc3/001_08.bvh", "cmu_daz_przestr/08_01.bvh",
                   "cmu_daz21_humanrobotgym/62_01.bvh", "bandai_namco_nc/dataset-1_bow_active_001.bvh",
                   "accad_male2_bvh/Male2_B9_WalkTurnLeft90.bvh")
REFERENCE_FRAMES = 240


def synthesis_reference(recipe, mocap_dir, clips=REFERENCE_CLIPS):
    """{clip: {"mean", "std"} of the first REFERENCE_FRAMES IMU frames [N, 15], as lists} under
    ``recipe``: what a test compares the bundled checkpoint against, so a synthesis change
    (equations, stencil, binding rules of a rig family) forces a retrain."""
    from . import sources
    out = {}
    for rel in clips:
        imu = sources.clip_from_bvh(mocap_dir / rel, 6, recipe=recipe)["imu"][:REFERENCE_FRAMES].double()
        out[rel] = {"mean": imu.mean(0).tolist(), "std": imu.std(0).tolist()}
    return out
