"""`dualpose bench synth|infer|live|bake|all`: speed figures measured side by side in one run."""
import time

import bpy

from .. import torch_env
from .common import add_json_flag, existing_file

DEFAULT_BVH = ("cmu_iclone_cc3/001_14.bvh", "cmu_daz_aclstm_extra/martial_06.bvh")   # 100 and 43 bones


def add_parser(sub):
    p = sub.add_parser("bench", help="benchmarks: synth, infer, live, bake (or all)")
    p.add_argument("what", choices=("synth", "infer", "live", "bake", "all"))
    p.add_argument("--bvh", nargs="+", help=f"clips for the synth benchmark (default: {', '.join(DEFAULT_BVH)} "
                                            "from ../shared/mocap)")
    p.add_argument("--model", help="checkpoint for bake (default: the bundled one)")
    p.add_argument("--seconds", type=float, default=20.0, help="duration of the live benchmark")
    p.add_argument("--runs", type=int, default=200, help="timed runs for infer and bake")
    add_json_flag(p)
    p.set_defaults(run=run)


def _default_bvh():
    from .. import paths
    return [paths.mocap_dir() / p for p in DEFAULT_BVH]


def bench_synth(path):
    """frames/s of the depsgraph path and of the torch FK path on the same clip."""
    from .. import mocap, rig, sampling, sensors
    from ..binding import Binding
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj, _ = mocap.import_bvh(existing_file(path))
    sensors.place(obj, 6)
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


def bench_infer(runs):
    """Median ms at batch 1 on 2 threads for every architecture, with FLOPs and the machine's matmul peak."""
    import torch

    from ...model import bench, networks, skeleton
    from ...model.posemodel import PoseModel
    rows = []
    for arch, layers in (("birnn", 2), ("seq", 1), ("seq", 3), ("seq", 6), ("dual", 1), ("dual", 3), ("dual", 6)):
        cfg = networks.model_config(arch=arch, layers=layers if arch != "birnn" else 1)
        model = PoseModel(cfg, skeleton.layout(6)).eval()
        t = bench.benchmark_inference(model, 6, runs=runs, threads=2)
        cost = networks.count_flops(model.net, 6)
        rows.append({"arch": arch, "layers": layers, "median_ms": round(t["median_ms"], 3),
                     "p90_ms": round(t["p90_ms"], 3), "mflops": round(cost["flops"] / 1e6, 1),
                     "params": cost["params"],
                     "gflops_per_s": round(cost["flops"] / t["median_ms"] / 1e6, 1)})
    torch.set_num_threads(2)
    a = torch.randn(1024, 1024)
    for _ in range(3):
        a @ a
    t0 = time.perf_counter()
    for _ in range(10):
        a @ a
    peak = 2 * 1024 ** 3 * 10 / (time.perf_counter() - t0) / 1e9
    return {"threads": 2, "models": rows, "matmul_peak_gflops": round(peak, 1)}


def run(args):
    torch_env.require_torch()
    out = {}
    if args.what in ("synth", "all"):
        out["synth"] = {"clips": [bench_synth(p) for p in (args.bvh or _default_bvh())]}
    if args.what in ("infer", "all"):
        out["infer"] = bench_infer(args.runs)
    if args.what in ("live", "all"):
        from ..live.bench import bench_live
        out["live"] = bench_live(seconds=args.seconds)
    if args.what in ("bake", "all"):
        from ..bake import bench_bake
        out["bake"] = bench_bake(args.model, runs=args.runs)
    if not args.json:
        _print(out)
    return out


def _print(out):
    for name, figures in out.items():
        print(f"[{name}]")
        for key, value in figures.items():
            if isinstance(value, list):
                for row in value:
                    print("  " + "  ".join(f"{k}={v}" for k, v in row.items()))
            else:
                print(f"  {key}: {value}")
