"""`dualpose bench synth`: torch FK sampling against Blender's own frame_set, on the same clip."""
import time

from ..core import paths

DEFAULT_BVH = ("cmu_iclone_cc3/001_14.bvh", "cmu_daz_aclstm_extra/martial_06.bvh")   # 100 and 43 bones


def default_bvh():
    return [paths.mocap_dir() / p for p in DEFAULT_BVH]


def bench_synth(path):
    """frames/s of the depsgraph path and of the torch FK path on the same clip."""
    from ..blender import rig, sampling, sources
    from ..blender.binding import Binding
    obj, _ = sources.armature_from_bvh(path, 6)
    action = obj.animation_data.action
    binding = Binding(obj)
    names = list(dict.fromkeys([s.bone for s in obj.dualpose.sensors] + [b for b in binding.bones if b]))
    frames = rig.frame_range(obj, action)
    sampling.sample_fast(obj, action, names, frames)   # warm-up
    fast = []
    for _ in range(5):
        t0 = time.perf_counter()
        world_fast = sampling.sample_fast(obj, action, names, frames)
        fast.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    world_ref = sampling.sample_blender(obj, names, frames)
    slow = time.perf_counter() - t0
    fast_s = sorted(fast)[len(fast) // 2]
    err = float((world_fast[..., :3, 3] - world_ref[..., :3, 3]).abs().max())
    return {"clip": str(path), "frames": len(frames), "bones": len(obj.data.bones),
            "blender_frames_per_s": round(len(frames) / slow, 1),
            "torch_frames_per_s": round(len(frames) / fast_s, 1), "ratio": round(slow / fast_s, 1),
            "max_position_diff_m": err}
