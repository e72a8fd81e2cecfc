"""`dualpose live`: real (or replayed) IMUs on serial ports drive an armature, headless.

The JSON summary has exactly: frames_received (per site), frames_applied, frames_dropped,
stale_events, latency_ms {p50, p99}, inference_ms {p50, p99}, main_thread_ms {p50, p99}, late,
calibrated, model (the checkpoint's path, or "direct"). See docs/live.md.
"""
import os
import tempfile
import time

from ...model.base import skeleton
from ...model.base.constants import RATE
from ...model.base.errors import DualPoseError
from ..core import protocols
from .argtypes import float_in, int_in, positive_float
from .common import UsageError, add_json_flag, saved_blend, writable_output


def add_parser(sub):
    p = sub.add_parser("live", help="drive an armature from serial IMUs (headless)")
    p.add_argument("--port", action="append", default=[], metavar="PORT",
                   help="serial port or pyserial URL; repeat it: ports bind to --sites in order")
    p.add_argument("--protocol", choices=protocols.NAMES, default="witmotion")
    p.add_argument("--baud", type=int_in(1), default=None, help="baud rate (default: the protocol's usual)")
    p.add_argument("--sites", default=None, help="comma-separated sites (default: the model's own, in its order)")
    p.add_argument("--ids", default=None, help="hub sensor ids per site, comma-separated (default 0,1,2...)")
    p.add_argument("--blend", metavar="IN.blend", help="a .blend holding the armature to drive")
    p.add_argument("--armature", help="armature object name (with --blend)")
    p.add_argument("--model", metavar="model.pt", help="checkpoint (default: the bundled one)")
    p.add_argument("--direct", action="store_true",
                   help="no network: each sensor's rotation drives its own segment")
    p.add_argument("--ui-load", type=float_in(0.0), default=0.0, metavar="MS",
                   help="simulate a busy Blender: MS ms of main-thread work after each pump (like Blender's C "
                   "drawing: the GIL released)")
    p.add_argument("--ui-load-python", action="store_true",
                   help="the simulated work holds the GIL, like Python draw code (the worst case)")
    p.add_argument("--calibrate", choices=("tpose", "npose", "none"), default="tpose",
                   help="pose held for the first --hold seconds (none: the armature's stored calibration)")
    p.add_argument("--hold", type=float_in(0.0), default=2.0, help="calibration hold, seconds")
    p.add_argument("--countdown", type=float_in(0.0), default=0.0, help="seconds before the hold starts")
    p.add_argument("--heading", choices=("mean", "pelvis", "none"), default="mean",
                   help="where the wearer's heading comes from (see docs/live.md)")
    p.add_argument("--seconds", type=positive_float(), default=None, help="stop after this long (default: Ctrl-C)")
    p.add_argument("--wait", type=float_in(0.0), default=0.0, help="wait up to this long for the ports to appear")
    p.add_argument("--record", metavar="OUT.blend", help="bake the shown poses into an action, save the .blend")
    p.add_argument("--take", metavar="OUT.take", help="record the raw take (written as it happens)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --record (kept as .blend1) or --take")
    p.add_argument("--ahead", type=int_in(0, 30), default=0, help="show the prediction K frames ahead (0-30)")
    p.add_argument("--root-motion", choices=("world", "in_place"), default="world",
                   help="world: the avatar travels (foot contact + root velocity); in_place: on the spot")
    p.add_argument("--list-ports", action="store_true", help="list serial ports and exit")
    add_json_flag(p)
    p.set_defaults(run=run, check=check)


def check(args):
    """Sites, ids and port bindings checked as usage, before Blender, torch or a port opens."""
    from ..core import portmap
    if args.list_ports:
        return
    if args.direct and args.model:
        raise UsageError("--direct runs no network: drop --model, or drop --direct", "dualpose live")
    args.sites = [s.strip() for s in args.sites.split(",")] if args.sites else _model_sites(args)
    try:
        args.ids = [int(i) for i in args.ids.split(",")] if args.ids else None
    except ValueError:
        raise UsageError(f"--ids {args.ids}: give whole numbers separated by commas, e.g. 0,1,2,3,4,5",
                         "dualpose live") from None
    args.bound = None   # a model unreadable before torch: bound by run() once it is read
    try:
        if args.sites is not None:
            args.bound = portmap.bind(args.sites, args.port, args.protocol, args.ids)
        elif not [p for p in args.port if p]:
            portmap.bind(skeleton.layout(6), args.port, args.protocol, args.ids)   # "no port given", now
    except DualPoseError as exc:
        raise UsageError(str(exc), "dualpose live") from None
    if not args.force:   # a recording never silently replaces a file (a take's journal included)
        for flag, out in (("--record", args.record), ("--take", args.take)):
            if not out:
                continue
            # a take's journal is TAKE.jsonl (core/take.py, which loads torch: not imported here)
            there = [p for p in (out, out + ".jsonl")[:2 if flag == "--take" else 1] if os.path.lexists(p)]
            if there:
                raise UsageError(f"{flag} {out}: {there[0]} already exists; give a new name, or add --force "
                                 "to replace it", "dualpose live")


def _model_sites(args):
    """The sites of the model that will run (--model, or the bundled one), without torch;
    --direct: the 6-sensor layout. None when the file cannot be read that way."""
    from ..core import paths, portmap
    if args.direct:
        return list(skeleton.layout(6))
    return portmap.model_sites(args.model or paths.bundled("dualpose.pt"))   # blender/sources.BUNDLED


def list_ports(args):
    from ..core.devices.ports import list_ports as _list
    found = _list()
    if not args.json:
        for p in found:
            print(f"{p.device:24s} {p.vid_pid or '-':10s} {p.description}")
        if not found:
            print("no serial ports found")
    return {"ports": [vars(p) for p in found]}


def _wait_for(paths, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end and not all("://" in p or os.path.exists(p) for p in paths):
        time.sleep(0.05)


def _armature(args):
    from ..blender import avatar, sources
    if not args.blend:
        sources.empty_scene(fps=int(RATE))
        return avatar.build_avatar()
    return sources.armature_from_blend(args.blend, args.armature)


def _kept(take_path):
    """Where the performance is kept after a failure: the take, or its journal."""
    for path in (take_path, f"{take_path}.jsonl") if take_path else ():
        if os.path.isfile(path):
            return f"; the take is kept at {path} (bake it with `dualpose bake --range --take {path}`)"
    return ""


def run(args):
    if args.list_ports:
        return list_ports(args)
    from ..core import torch_env
    torch_env.require_torch()
    from ..blender import live
    from ..blender.keying import record_action
    sites, bound = args.sites, args.bound   # bound by check(), before any work
    if sites is None:   # check() could not read the model's sites: its full load says why, or gives them
        from ...model.network import checkpoint
        from ..blender import sources
        from ..core import portmap
        sites = list(checkpoint.read(sources.resolve(args.model))["sites"])
        bound = portmap.bind(sites, args.port, args.protocol, args.ids)
    for out in (args.record, args.take):   # a bad output path fails now, not after the performance
        if out:
            writable_output(out)
    obj = _armature(args)
    predictor, what, name = live.predictor_for(sites, args.model, direct=args.direct)
    calibration = live.stored_calibration(obj, sites) if args.calibrate == "none" else None
    take_path = args.take
    if args.record and not take_path:
        take_path = os.path.join(tempfile.gettempdir(), f"dualpose-{os.getpid()}.take")
    loop = live.make_loop(sites, bound, args.protocol, obj=obj, baud=args.baud, predictor=predictor,
                             calibration=calibration, ahead=args.ahead, take_path=take_path, model=name,
                          ui_load=args.ui_load / 1000.0, ui_load_gil=args.ui_load_python)
    loop.session.root_motion.set_mode(args.root_motion)
    if args.root_motion == "world":
        from ..core.rootmotion import describe
        what += "; " + describe(predictor)
    if args.calibrate != "none":
        loop.session.calibrate(None, args.calibrate, args.hold, args.countdown, args.heading)
    if not args.json:
        print(f"live: {len(sites)} sites on {len(bound)} port(s), {args.protocol}; {what}; "
              f"driving '{obj.name}'", flush=True)
    _wait_for(list(bound), args.wait)
    from ..core.take import TakeNotSaved
    unsaved = None
    try:
        summary = loop.run_headless(args.seconds)
    except TakeNotSaved as exc:   # the take file failed; its journal holds it all: save the .blend anyway
        unsaved, summary = exc, loop.summary()
    try:
        if loop.session.calibrated and args.calibrate != "none":
            live.store_calibration(obj, sites, loop.session.calibration)
        if args.record:
            record_action(obj, loop.take)
            saved_blend(os.path.abspath(args.record), keep_previous=True)
    except Exception as exc:   # the performance is in the take (or its journal): keep it and say where
        raise DualPoseError(f"{exc}{_kept(take_path)}") from None
    if unsaved is not None:
        saved = f"; the .blend was saved as {args.record}" if args.record else ""
        raise DualPoseError(f"{unsaved}{saved}")
    if take_path and take_path != args.take and os.path.exists(take_path):
        os.unlink(take_path)  # the scratch take behind --record, once the .blend is saved
    if not args.json:
        for _t, kind, text in loop.session.messages:
            print(f"  {kind}: {text}")
        lat = summary["latency_ms"]
        print(f"received {sum(summary['frames_received'].values())} samples, applied {summary['frames_applied']} "
              f"frames, dropped {summary['frames_dropped']}, stale events {summary['stale_events']}, "
              f"latency p50 {lat['p50']} ms / p99 {lat['p99']} ms, main thread p99 "
              f"{summary['main_thread_ms']['p99']} ms, inference p99 {summary['inference_ms']['p99']} ms, "
              f"calibrated {summary['calibrated']}")
    return summary
