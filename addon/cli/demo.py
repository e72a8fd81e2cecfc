"""`dualpose demo`: the whole pipeline on an embedded take, no hardware, no downloads."""
import sys

from ..core import torch_env
from .common import add_json_flag, existing_file


def add_parser(sub):
    p = sub.add_parser("demo", help="replay a take over ptys, drive the avatar live, bake, render")
    p.add_argument("--bvh", help="use your own mocap instead of the bundled take")
    p.add_argument("--model", help="checkpoint (default: the bundled one)")
    p.add_argument("--out", default="out/demo", help="folder for demo.blend, demo.png, demo.json")
    add_json_flag(p)
    p.set_defaults(run=run)


def run(args):
    torch_env.require_torch()
    from ..blender import demo
    if args.bvh:
        existing_file(args.bvh)

    def progress(text):
        print(f"demo: {text}", file=sys.stderr, flush=True)

    summary = demo.run(args.out, bvh=args.bvh, model_path=args.model, progress=progress)
    if not args.json:
        for key, value in summary.items():
            print(f"{key:20s} {value}")
    return summary
