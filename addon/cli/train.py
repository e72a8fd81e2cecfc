"""`dualpose train` and `dualpose eval`."""
import sys

from ...model.base.config import SENSED_MODES
from ...model.base.errors import DualPoseError
from ..core import torch_env
from ..core.progress import Progress
from .argtypes import float_in, int_in
from .common import add_json_flag, existing_file, strict_json


def add_parser(sub):
    p = sub.add_parser("train", help="train a pose network on synthesized clips")
    from .options import add_train_arguments
    add_train_arguments(p)
    add_json_flag(p)
    p.set_defaults(run=run_train)

    p = sub.add_parser("eval", help="evaluate a checkpoint on clips or BVH files")
    p.add_argument("--model", help="checkpoint (.pt; default: the bundled one)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", nargs="+", metavar="DIR", help="dataset folders")
    src.add_argument("--bvh", nargs="+", metavar="FILE", help="BVH files, synthesized with the model's layout")
    src.add_argument("--fbx", nargs="+", metavar="FILE", dest="bvh",   # one input path: mocap.py reads by suffix
                     help="FBX files (Blender's own FBX importer), synthesized with the model's layout")
    p.add_argument("--json", metavar="REPORT.json", nargs="?", const="-",
                   help="write the report as JSON (to a file, and always as the last stdout line)")
    p.add_argument("--runs", type=int_in(1), default=200, help="timed inference runs (median reported)")
    p.add_argument("--sensed", choices=SENSED_MODES,
                   help="override the checkpoint's sensed-segment output step (ablations)")
    p.add_argument("--smooth", type=float_in(0.01, 1.0), help="override the checkpoint's output filter")
    p.add_argument("--max-step", type=float_in(0.0), metavar="CAP",
                   help="override the checkpoint's cap on the output filter's steps (0: none)")
    p.add_argument("--anchor", type=float_in(0.0), metavar="FRAMES",
                   help="override the checkpoint's forecast anchor (0: off)")
    p.add_argument("--knee-hinge", choices=("on", "off"),
                   help="override the checkpoint's knee-hinge output step")
    p.add_argument("--spread", choices=("on", "off"),
                   help="override the checkpoint's spread of the sensed corrections up the spine and arms")
    p.add_argument("--smooth-aligned", choices=("on", "off"),
                   help="override the output filter's alignment (on: each frame averaged with the last "
                        "output's forecast of the same instant)")
    p.add_argument("--root-plot", metavar="PATHS.svg",
                   help="also draw the first clip's estimated and true root paths from above (SVG)")
    p.set_defaults(run=run_eval)


def _epoch_progress():
    """Steps on one throttled Progress line per epoch; the validation error closes it on a line of its own."""
    bars = {}

    def report(epoch, step, steps, train_loss, val_loss):
        if epoch not in bars:
            bars[epoch] = Progress(f"epoch {epoch + 1}", steps)
        bars[epoch].update(step, f"train {train_loss * 1e4:.2f} (x1e-4 m^2)")
        if val_loss is not None:
            bars.pop(epoch).finish()
            sys.stderr.write(f"epoch {epoch + 1}: train {train_loss * 1e4:.2f} val {val_loss * 1e4:.2f} (x1e-4 m^2)\n")
            sys.stderr.flush()
    return report


def run_train(args):
    torch_env.require_torch()
    from ...model.training import train
    summary = train.run(args, progress=_epoch_progress())
    for skip in summary["skipped"]:   # never silently: each skipped clip and why, on stderr and in the JSON
        print(f"skipped {skip['clip']} ({skip['frames']} frames): {skip['why']}", file=sys.stderr)
    if summary["short_clips_padded"]:
        print(f"{summary['short_clips_padded']} clips shorter than a window trained with a padded history",
              file=sys.stderr)
    summary["synthesis_reference"] = _stamp_synthesis(summary["out"])
    if not args.json:
        print(f"best validation {summary['best_val'] * 1e4:.2f} x1e-4 m^2 -> {summary['out']}")
    return summary


def _stamp_synthesis(path):
    """Pin the synthesis the model was trained on: reference clips' IMU statistics go into the
    checkpoint's meta (blender/synth.synthesis_reference), so a later change is caught."""
    from ...model.base import files
    from ...model.network import checkpoint
    from ..blender import synth
    from ..core import paths
    mocap = paths.mocap_dir()
    if not all((mocap / rel).is_file() for rel in synth.REFERENCE_CLIPS):
        print(f"note: no reference clips under {mocap}: the checkpoint carries its recipe but no synthesis "
              "reference", file=sys.stderr)
        return False
    ckpt = checkpoint.read(path)
    ckpt["meta"]["synthesis_reference"] = synth.synthesis_reference(ckpt["meta"]["synthesis"], mocap)
    files.save_torch(ckpt, path)
    return True


def clips_from_bvh(paths, sites, recipe=None):
    from ..blender import sources
    return [sources.clip_from_bvh(existing_file(path), len(sites), recipe=recipe) for path in paths]


def run_eval(args):
    torch_env.require_torch()
    import json
    import pathlib

    from ...model.base import dataset
    from ...model.training import data, evaluate
    from ..blender import sources
    model, _ = sources.load_checkpoint(existing_file(args.model) if args.model else None)
    model.sensed = args.sensed or model.sensed   # overrides for ablations; the checkpoint's otherwise
    model.smooth = args.smooth or model.smooth
    model.anchor = model.anchor if args.anchor is None else args.anchor
    model.knee_hinge = model.knee_hinge if args.knee_hinge is None else args.knee_hinge == "on"
    model.spread = model.spread if args.spread is None else args.spread == "on"
    model.smooth_aligned = model.smooth_aligned if args.smooth_aligned is None else args.smooth_aligned == "on"
    model.max_step = model.max_step if args.max_step is None else args.max_step
    if args.bvh:
        clips = clips_from_bvh(args.bvh, model.sites, model.synthesis)
    else:
        clips = [dataset.load_clip(f) for f in data.clip_files(args.data)]
    data.check_sites(clips, model.sites)
    clips = [c for c in clips if c["imu"].shape[0] >= data.WINDOW + data.FUTURE]
    if not clips:
        raise DualPoseError(f"no clip is long enough to evaluate ({data.WINDOW + data.FUTURE} frames at 60 Hz)")
    report = evaluate.evaluate(model, clips, runs=args.runs)
    print(evaluate.table(report))
    if args.root_plot:
        report["root_plot"] = _root_plot(model, clips[0], args.root_plot)
    if args.json and args.json != "-":
        pathlib.Path(args.json).write_text(json.dumps(strict_json(report), indent=2, allow_nan=False))
    args.json = bool(args.json)
    return report


def _root_plot(model, clip, path):
    """The clip's pelvis from above: the truth and the fused estimate, started together."""
    import pathlib

    from ...model.root import rootmetrics
    from ..formats import rootplot
    tr = rootmetrics.trajectories(model, clip)
    est = tr["est"] - tr["est"][0] + tr["true"][0]
    name = pathlib.Path(str(clip["source"].get("file", "clip"))).stem
    svg = rootplot.svg({"truth": tr["true"][:, :2].tolist(), f"DualPose ({tr['source']})": est[:, :2].tolist()},
                       f"{name}: pelvis from above")
    pathlib.Path(path).write_text(svg)
    return str(path)
