"""`dualpose bench bake`: a 30-frame bake in bulk against a keyframe_insert loop writing the same keys."""
import statistics
import time

from ..core import paths


def _median_ms(fn, runs):
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def bench_bake(model_path=None, runs=50, bvh=None):
    """Median ms of a 30-frame bake on the 100-bone CC3 rig, warm, in two parts measured side by side:

    - the key writers alone, from the same predicted poses into the same action: the bulk writer
      (keying.key_pose: animdata.write_keys) against a keyframe_insert loop (one bone and frame at a
      time); ``speedup`` is their ratio;
    - the whole bake (binding, IMU history, inference and writing) against inference plus the
      keyframe_insert loop; ``speedup_end_to_end`` is that ratio (inference is the same in both).
    """
    from ..blender import animdata, keying, sources
    from ..blender.bake import bake, history, imu_index, predict
    model = sources.load_model(model_path)
    bvh = bvh or paths.mocap_dir() / "cmu_iclone_cc3" / "001_08.bvh"
    obj, _ = sources.armature_from_bvh(bvh, len(model.sites))
    frame = 200
    summary = bake(obj, model, frame, mode="insert")   # warm-up
    bulk = _median_ms(lambda: bake(obj, model, frame, mode="insert"), runs)
    action = animdata.action_of(obj)
    clip, start = history(obj, action, frame, recipe=getattr(model, "synthesis", None))
    index, step = imu_index(clip, frame, start)
    applier = keying.Applier(obj)
    local = predict(model, clip, index)[1:31]
    frames = [frame + step * (t + 1) for t in range(local.shape[0])]
    infer = _median_ms(lambda: predict(model, clip, index), runs)
    # Interleaved, so that both writers see the same machine load.
    write, loop = [], []
    for _ in range(max(3, runs // 10)):
        write.append(_median_ms(lambda: keying.key_pose(obj, action, applier, local, frames), 10))
        loop.append(_median_ms(lambda: keying.key_pose_one_by_one(applier, local, frames), 1))
    write, loop = statistics.median(write), statistics.median(loop)
    return {"rig": str(bvh), "bones_in_rig": len(obj.data.bones), "bones_keyed": summary["bones"],
            "channels": summary["channels"], "frames": 30,
            "bulk_write_ms_median": round(write, 2), "keyframe_insert_ms_median": round(loop, 2),
            "speedup": round(loop / write, 1),
            "bake_ms_median": round(bulk, 2), "inference_ms_median": round(infer, 2),
            "speedup_end_to_end": round((infer + loop) / bulk, 1)}
