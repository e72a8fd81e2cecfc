"""`dualpose synth`: IMU streams + ground truth from BVH files or a .blend's armature."""
import time

from ...model.base.errors import DualPoseError
from ..core import torch_env
from ..core.progress import Progress
from . import signals
from .common import add_json_flag, existing_file


def add_parser(sub):
    p = sub.add_parser("synth", help="synthesize IMU datasets (.pt per clip) from mocap")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--bvh", nargs="+", metavar="FILE", help="BVH files (or AMC files) to import and synthesize")
    src.add_argument("--fbx", nargs="+", metavar="FILE", dest="bvh",   # one input path: mocap.py reads by suffix
                     help="FBX files, read by Blender's own FBX importer (its one animated armature)")
    src.add_argument("--amc", nargs="+", metavar="FILE", help="ASF/AMC motions (CMU's and HDM05's format)")
    src.add_argument("--blend", metavar="FILE", help="a .blend holding the armature")
    p.add_argument("--asf", metavar="FILE", help="the ASF skeleton of the --amc motions (default: the .asf "
                   "beside each, e.g. HDM_bd.asf for HDM_bd_*.amc)")
    p.add_argument("--armature", help="armature object name (with --blend)")
    p.add_argument("--action", help="action name (default: the armature's own, or every action with --all)")
    p.add_argument("--layout", type=int, choices=(6, 8, 10, 12), default=6, help="sensor layout")
    p.add_argument("--noise", action="store_true", help="add sensor noise augmentation (see docs)")
    p.add_argument("--method", choices=("auto", "fast", "blender"), default="auto",
                   help="fast torch FK, or Blender's own evaluation (default: auto)")
    p.add_argument("--imu", choices=("physical", "paper"), default="physical",
                   help="accelerations: low-passed over a 4-frame stencil like a real sensor's (default), "
                        "or the paper's Eq. 1 as printed (see model/synthesis/imu.py)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--plot", metavar="FILE", help="draw the first clip's streams as SVG "
                   "(a name not ending in .svg, e.g. streams.png, is written as the .svg beside it)")
    add_json_flag(p)
    p.set_defaults(run=run)


def _clips_from_bvh(args):
    from ...model.base import dataset
    from ..blender import animdata, sources
    for path in args.bvh or args.amc:
        obj, fps = sources.armature_from_bvh(existing_file(path), args.layout, args.asf)
        yield obj, animdata.action_of(obj), fps, {"file": str(path), "licence": dataset.licence_tag(path)}


def _clips_from_blend(args):
    import bpy

    from ...model.base import dataset
    from ..blender import animdata, sensors, sources
    obj = sources.armature_from_blend(args.blend, args.armature)
    if not obj.dualpose.sensors:
        sensors.place(obj, args.layout)
    action = bpy.data.actions.get(args.action) if args.action else animdata.action_of(obj)
    if args.action and action is None:
        raise DualPoseError(f"no action '{args.action}' in {args.blend}")
    yield obj, action, None, {"file": str(args.blend), "licence": dataset.licence_tag(args.blend)}


def run(args):
    inputs = args.bvh or args.amc
    if args.asf:
        existing_file(args.asf)
    for path in inputs or ():   # every input and the output folder checked before any work
        existing_file(path)
    torch_env.require_torch()
    from ...model.base import dataset
    from ...model.synthesis import imu
    from ..blender import mocap, synth
    for path in args.bvh or ():   # every file's contents too: a bad third file fails before the first clip
        mocap.check_bvh(path)
    sources = _clips_from_bvh(args) if inputs else _clips_from_blend(args)
    files, frames, seconds, t0 = [], 0, 0.0, time.perf_counter()
    count = len(inputs) if inputs else 1
    # One output file per clip: names that would collide get a suffix (decided before any work).
    names = dataset.unique_names([{"file": str(p)} for p in inputs]) if inputs else [None]
    try:
        with Progress("synth", count) as progress:
            for i in range(count):
                with signals.whole():   # a stop waits for the clip in hand: written whole, or not begun
                    obj, action, fps, source = next(sources)
                    clip = synth.synthesize(obj, action=action, fps=fps, method=args.method, source=source,
                                            recipe=imu.PAPER if args.imu == "paper" else imu.RECIPE)
                    if args.noise:
                        from ...model.training import augment
                        clip["imu"] = augment.corrupt(clip["imu"], seed=i)
                    files.append(str(dataset.save_clip(clip, args.out, names[i])))
                    frames += clip["imu"].shape[0]
                    seconds += clip["imu"].shape[0] / clip["fps"]
                    if args.plot and i == 0:
                        from ..formats import charts
                        plot = str(charts.streams(clip, args.plot))
                progress.update(i + 1, obj.name)
    except KeyboardInterrupt as exc:
        exc.note = f"{len(files)} of {count} clips written whole to {args.out}, none half-written"
        raise
    elapsed = time.perf_counter() - t0
    summary = {"clips": len(files), "frames": frames, "seconds": round(seconds, 2),
               "frames_per_s": round(frames / elapsed, 1), "files": files}
    if args.plot:
        summary["plot"] = plot
    if not args.json:
        print(f"{len(files)} clips, {frames} frames ({seconds:.1f} s of motion) -> {args.out}")
        if args.plot:
            print(f"streams chart -> {plot}")
    return summary
