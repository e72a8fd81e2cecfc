"""`dualpose replay`: stream a take, or a BVH clip's synthesized IMUs, as real sensor bytes.

Opens pseudo-terminals (devices/emulator), prints one path per port (flushed), then streams
at real rate in the chosen protocol, optionally with faults. A BVH clip goes through the
synthesis pipeline (import_bvh, sensors.place, synthesize) and then back to what a real
sensor reports (live/emulate.py: gravity added back, sensor frame, that protocol's axes).
The stream opens with a hold of the calibration pose (default 2.5 s, longer than live's
2 s calibration hold, so the hold never takes in the first moving frame).
"""
import os
import sys
import threading
import time

from ...model.base.constants import RATE
from ...model.base.errors import DualPoseError
from ..core import protocols
from .argtypes import float_in, positive_float
from .common import UsageError, add_json_flag, existing_file


def add_parser(sub):
    p = sub.add_parser("replay", help="stream a take or BVH clip as serial IMU bytes over pseudo-terminals")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--take", metavar="FILE", help="a take recorded by `dualpose live --take`")
    src.add_argument("--bvh", metavar="FILE", help="a BVH clip: its 6 virtual IMUs are synthesized")
    p.add_argument("--protocol", choices=protocols.NAMES, default="hub-bin")
    p.add_argument("--ports", type=int, choices=(1, 6), default=None,
                   help="1 (hub protocols) or 6 (one per sensor; WitMotion and RVC need 6)")
    p.add_argument("--rate", type=positive_float(), default=RATE, help="frames per second")
    p.add_argument("--garbage-rate", type=float_in(0.0, 1.0), default=0.0, help="chance of junk bytes before a sample")
    p.add_argument("--drop-rate", type=float_in(0.0, 1.0), default=0.0, help="chance a sample is not sent")
    p.add_argument("--split", action="store_true", help="split writes at random points")
    p.add_argument("--unplug-after", type=positive_float(), default=None, metavar="S",
                   help="unplug every port after S s")
    p.add_argument("--replug-delay", type=float_in(0.0), default=0.5, help="seconds unplugged")
    p.add_argument("--seconds", type=positive_float(), default=None, help="stop after S s (the take loops if shorter)")
    p.add_argument("--hold", type=float_in(0.0), default=2.5, help="seconds of calibration pose first")
    p.add_argument("--hold-pose", choices=("tpose", "npose", "first"), default=None,
                   help="pose of the hold (default: tpose for --bvh, the first frame for --take)")
    p.add_argument("--mount", type=int, default=0, metavar="SEED",
                   help="strap the sensors with random tilts in a random heading (0: exactly on the virtual ones)")
    p.add_argument("--link", metavar="PREFIX",
                   help="keep symlinks PREFIX0, PREFIX1... pointing at the current ptys (stable across an unplug)")
    add_json_flag(p)
    p.set_defaults(run=run, check=check)


def check(args):
    """The port count a protocol needs, checked before Blender or torch loads."""
    proto = protocols.get(args.protocol)
    args.ports = args.ports or (6 if proto.per_port else 1)
    if proto.per_port and args.ports != 6:
        raise UsageError(f"{args.protocol} carries no sensor id: use --ports 6 (one port per sensor)",
                         "dualpose replay")


def bvh_frames(path, hold_pose="tpose", mount_seed=0, gyro=True):
    """(sites, frames for the emulator) from a BVH clip; the first frame is the hold pose."""
    import torch

    from ...model.base.dataset import ACC, GYRO, ROT
    from ..blender import sources
    from ..core import calibration
    from ..core.sim import emulate
    clip = sources.clip_from_bvh(existing_file(path), 6)   # its importer's chatter: cli/chatter.py
    sites = list(clip["sites"])
    imu = clip["imu"].to(torch.float64)
    t, n = imu.shape[:2]
    pose_rot = None if hold_pose == "first" else calibration.targets(sites, hold_pose)
    mount, heading = emulate.random_mounts(n, mount_seed, pose_rot=pose_rot) if mount_seed else (None, None)
    frames = emulate.sensor_readings(imu[..., ROT].reshape(t, n, 3, 3), imu[..., ACC], imu[..., GYRO],
                                     mount, heading, gyro)
    if hold_pose != "first":
        frames.insert(0, emulate.pose_readings(sites, hold_pose, mount, heading, gyro))
    return sites, frames


def take_frames(path, gyro=True):
    """(sites, frames) from a recorded take's raw samples: frame k is each sensor's k-th sample."""
    from ..core import take as takefile
    tk = takefile.load(path)   # the take, or its recovery journal after a crash (as bake reads it)
    raw, sites = tk["raw"], list(tk["sites"])
    per = [[] for _ in sites]
    for i, s in enumerate(raw["sensor"].tolist()):
        g = tuple(raw["gyro"][i].tolist()) if gyro and bool(raw["has_gyro"][i]) else None
        per[s].append((tuple(raw["quat"][i].tolist()), tuple(raw["acc"][i].tolist()), g))
    count = min(len(p) for p in per)
    if count == 0:
        raise DualPoseError(f"{path}: the take has no samples from {sites[[len(p) for p in per].index(0)]}")
    return sites, [[p[k] for p in per] for k in range(count)]


def _stale_pty_link(path):
    """A symlink to a pty, left by an earlier replay: safe to replace."""
    return os.path.islink(path) and os.readlink(path).startswith("/dev/pts/")


class Links:
    """Symlinks PREFIX<i> -> current pty path, replaced atomically."""

    def __init__(self, prefix, count):
        self.prefix = prefix
        folder = os.path.dirname(os.path.abspath(prefix))
        if not os.path.isdir(folder):
            raise DualPoseError(f"--link {prefix}: the folder {folder} does not exist; create it first")
        for i in range(count):   # never replace (and later delete) a user's file
            link = f"{prefix}{i}"
            if os.path.lexists(link) and not _stale_pty_link(link):
                raise DualPoseError(f"--link {prefix}: {link} already exists; choose a prefix naming no "
                                    "existing file (it would be replaced, then deleted)")

    def point(self, paths):
        out = []
        for i, target in enumerate(paths):
            link = f"{self.prefix}{i}"
            tmp = f"{link}.tmp{os.getpid()}"
            os.symlink(target, tmp)
            os.replace(tmp, link)
            out.append(link)
        return out

    def remove(self, count):
        for i in range(count):
            try:
                os.unlink(f"{self.prefix}{i}")
            except FileNotFoundError:
                pass


def run(args):
    from ..core import torch_env
    torch_env.require_torch()
    from ..core.devices.emulator import Emulator
    proto = protocols.get(args.protocol)
    ports = args.ports   # checked by check()
    if args.bvh:
        sites, frames = bvh_frames(args.bvh, args.hold_pose or "tpose", args.mount, proto.gyro)
    else:
        sites, frames = take_frames(args.take, proto.gyro)
    if len(sites) != ports and ports != 1:
        raise DualPoseError(f"{len(sites)} sensors but --ports {ports}: use --ports 1 (hub) or one per sensor")
    links = Links(args.link, ports) if args.link else None
    lock = threading.Lock()

    def replugged(paths):
        with lock:
            shown = links.point(paths) if links else paths
            if not links:
                print("# replugged: " + " ".join(shown), flush=True)

    emu = Emulator(frames, proto.emulator, per_sensor_ports=ports > 1, rate=args.rate, hold_seconds=args.hold,
                   loop=args.seconds is not None, garbage_rate=args.garbage_rate, drop_rate=args.drop_rate,
                   split_rate=0.3 if args.split else 0.0, unplug_after=args.unplug_after,
                   replug_delay=args.replug_delay, on_replug=replugged)
    paths = emu.open()
    shown = paths
    try:   # from the first link on: Ctrl-C or SIGTERM at any moment removes them
        shown = links.point(paths) if links else paths
        for p in shown:
            print(p, flush=True)
        emu.start()
        if args.seconds is None:
            while not emu.wait(0.2):
                pass
        else:
            time.sleep(args.seconds)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        if links:
            links.remove(len(paths))
    sent = [st for port in emu.sent for _, _, st in port]
    if not args.json:
        print(f"replayed {len(frames)} frames of {len(sites)} sensors in {args.protocol}", file=sys.stderr)
    return {"ports": shown, "protocol": args.protocol, "sites": sites, "frames": len(frames),
            "hold_seconds": args.hold, "samples_sent": sent.count("ok"), "samples_dropped": sent.count("dropped"),
            "samples_unplugged": sent.count("unplugged")}
