"""`dualpose bake`: predicted future frames written as keyframes, saved to a .blend."""

from ..core.options import BAKE_MODES
from .argtypes import int_in
from .common import UsageError, add_json_flag, existing_file, saved_blend


def add_parser(sub):
    p = sub.add_parser("bake", help="bake the model's predicted frames as keyframes")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--blend", metavar="IN.blend", help="a .blend holding the armature")
    src.add_argument("--bvh", metavar="FILE", help="a BVH to import and bake onto")
    src.add_argument("--fbx", metavar="FILE", dest="bvh",   # one input path: mocap.py reads by suffix
                     help="an FBX to import (Blender's own FBX importer) and bake onto")
    p.add_argument("--armature", help="armature object name (with --blend; not needed where it holds one)")
    p.add_argument("--model", help="checkpoint (default: the bundled one)")
    p.add_argument("--frame", type=int, help="bake after this frame (needs 50 IMU frames before it)")
    p.add_argument("--range", action="store_true",
                   help="bake range: reconstruct every frame from the IMU (the offline clean-up workflow)")
    p.add_argument("--take", metavar="FILE.take", help="with --range: the IMU of a recorded take instead of the action")
    p.add_argument("--frames", type=int_in(1, 30), default=30, help="how many predicted frames (1..30)")
    p.add_argument("--mode", choices=BAKE_MODES, default="new-action",
                   help="new-action keeps the user's action untouched; insert/replace write into it")
    p.add_argument("--interpolation", choices=("CONSTANT", "LINEAR", "BEZIER"), default="LINEAR")
    p.add_argument("--out", required=True, metavar="OUT.blend", help="where to save the result")
    add_json_flag(p)
    p.set_defaults(run=run, check=check)


def check(args):
    """Usage rules argparse cannot say, checked before Blender or the model loads."""
    if args.take and not args.range:
        raise UsageError("--take needs --range (bake range from the take's IMU)", "dualpose bake")
    if not args.range and args.frame is None:
        raise UsageError("give --frame F (bake after F) or --range (reconstruct every frame)", "dualpose bake")
    if args.range and args.frame is not None:
        raise UsageError("--frame and --range exclude each other: bake after one frame, or the whole range",
                         "dualpose bake")


def run(args):
    from ..blender import bake, sensors, sources
    for given in (args.bvh, args.blend, args.model):   # a take may be only its recovery journal
        if given:
            existing_file(given)
    model = sources.load_model(args.model)
    if args.bvh:
        obj, _ = sources.armature_from_bvh(args.bvh)
    else:
        obj = sources.armature_from_blend(args.blend, args.armature)
    if not obj.dualpose.sensors:
        sensors.place(obj, len(model.sites))
    if args.range:
        summary = bake.reconstruct_range(obj, model, args.take, args.mode, args.interpolation)
    else:
        summary = bake.bake(obj, model, args.frame, args.frames, args.mode, args.interpolation)
    saved_blend(args.out, keep_previous=True)   # onto its own --blend: the previous file as .blend1
    summary["blend"] = str(args.out)
    if not args.json:
        print(f"baked {summary['frames_baked']} frames ({summary['first_frame']}..{summary['last_frame']}) "
              f"on {summary['bones']} bones from '{summary.get('source_action')}' into '{summary['action']}' "
              f"-> {args.out}")
    return summary
