"""`dualpose bench bake`: a 30-frame bake in bulk against a keyframe_insert loop writing the same keys."""
import statistics
import time

from ..core import paths


def bench_bake(model_path=None, runs=50, bvh=None):
    """Median ms of a 30-frame bake (inference included) on the 100-bone CC3 rig, side by side
    with a keyframe_insert loop writing the same keys."""
    from ..blender import animdata, keying, sources
    from ..blender.bake import bake, history, imu_index, predict
    model = sources.load_model(model_path)
    bvh = bvh or paths.mocap_dir() / "cmu_iclone_cc3" / "001_08.bvh"
    obj, _ = sources.armature_from_bvh(bvh, len(model.sites))
    frame = 200
    bake(obj, model, frame, mode="insert")   # warm-up
    bulk = []
    for _ in range(runs):
        t0 = time.perf_counter()
        summary = bake(obj, model, frame, mode="insert")
        bulk.append((time.perf_counter() - t0) * 1e3)
    # The same keys through keyframe_insert, one bone and frame at a time.
    clip, start = history(obj, animdata.action_of(obj), frame)
    index, step = imu_index(clip, frame, start)
    applier = keying.Applier(obj)
    slow = []
    for _ in range(max(3, runs // 10)):
        t0 = time.perf_counter()
        local = predict(model, clip, index)[1:31]
        keying.key_pose_one_by_one(applier, local, [frame + step * (t + 1) for t in range(local.shape[0])])
        slow.append((time.perf_counter() - t0) * 1e3)
    med, ref = statistics.median(bulk), statistics.median(slow)
    return {"rig": str(bvh), "bones_in_rig": len(obj.data.bones), "bones_keyed": summary["bones"],
            "channels": summary["channels"], "frames": 30, "bulk_ms_median": round(med, 2),
            "keyframe_insert_ms_median": round(ref, 2), "speedup": round(ref / med, 1),
            "inference_ms": summary["ms"]["inference"], "writing_ms": summary["ms"]["writing"]}
