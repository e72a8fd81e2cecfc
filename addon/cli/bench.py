"""`dualpose bench synth|infer|tick|live|bake|fidelity|train|all`: figures measured side by side in one run."""
import sys

from ..core import torch_env
from .argtypes import float_in, int_in, positive_float
from .common import add_json_flag, existing_file


def add_parser(sub):
    p = sub.add_parser("bench", help="benchmarks: synth, infer, tick, live, bake, fidelity, robustness, train "
                       "(or all)")
    p.add_argument("what", choices=("synth", "infer", "tick", "live", "bake", "fidelity", "train", "robustness",
                                    "all"))
    p.add_argument("--bvh", nargs="+", help="clips for the synth and fidelity benchmarks "
                   "(default: a 100-bone CC3 and a 43-bone Daz clip; three CMU walks for fidelity)")
    p.add_argument("--model", help="checkpoint for tick, bake and live (default: the bundled one)")
    p.add_argument("--seconds", type=positive_float(), help="duration of the live benchmark (default 20) and of "
                   "tick's 60 Hz part (default 5)")
    p.add_argument("--ui-load", type=float_in(0.0), default=0.0, metavar="MS",
                   help="live: a simulated viewport redraw of MS ms after each main-thread pump (C drawing: "
                   "the GIL released)")
    p.add_argument("--ui-load-python", action="store_true",
                   help="live: the simulated redraw holds the GIL, like Python draw code (the worst case)")
    p.add_argument("--direct", action="store_true", help="live: no network (sensors drive their segments)")
    p.add_argument("--no-worker", action="store_true",
                   help="live: inference on the main thread, as before the worker (for comparison)")
    p.add_argument("--acc-lowpass", type=float_in(0.0, 29.9), metavar="HZ",
                   help="fidelity: also each signal through this input low-pass, as a network trained with "
                   "`train --acc-lowpass HZ` sees it (default: the bundled model's, none today)")
    p.add_argument("--quick", action="store_true", help="robustness: a smoke run (two clips, one row per kind)")
    p.add_argument("--drift-seconds", type=positive_float(), metavar="S",
                   help="robustness: length of the heading-drift runs (default 300; --quick 30)")
    p.add_argument("--only", metavar="TEXT",
                   help="robustness: only the rows whose name holds TEXT (and their clean runs)")
    p.add_argument("--runs", type=int_in(1), help="timed runs for infer and bake (default 200), back-to-back "
                   "rounds for tick (default 600), timed training steps per thread count for train (default 20)")
    p.add_argument("--data", nargs="+", metavar="DIR", help="train: training clips (.pt files or folders; default: "
                   "the bundled synthetic take)")
    p.add_argument("--batch", type=int_in(1), default=64, help="train: windows per step (default 64, the recipe's)")
    p.add_argument("--threads", type=int_in(1), nargs="+", default=[1, 2],
                   help="train: torch thread counts, taking turns (default 1 2)")
    p.add_argument("--baseline", metavar="COMMIT", help="train: also time this commit's training step, side by "
                   "side (its model/ by git archive; needs this git checkout)")
    add_json_flag(p)
    p.set_defaults(run=run)


def run(args):
    torch_env.require_torch()
    out = {}
    if args.what in ("synth", "all"):
        from ..bench import synth
        out["synth"] = {"clips": [synth.bench_synth(existing_file(p)) for p in (args.bvh or synth.default_bvh())]}
    if args.what in ("infer", "all"):
        from ..bench import infer
        out["infer"] = infer.bench_infer(args.runs or 200)
    if args.what in ("tick", "all"):
        from ..bench import tick
        out["tick"] = tick.bench_tick(runs=args.runs or 600, seconds=args.seconds or 5.0, model=args.model)
        if args.what == "tick" and args.json:   # its headline figures at the top level too (issue 24)
            out.update({k: out["tick"][k] for k in ("step_ms", "core_share", "stages")})
    if args.what in ("live", "all"):
        from ..bench import live
        out["live"] = live.bench_live(seconds=args.seconds or 20.0, model=args.model, ui_load_ms=args.ui_load,
                                      ui_load_gil=args.ui_load_python, direct=args.direct,
                                      worker=not args.no_worker)
    if args.what in ("bake", "all"):
        from ..bench import bake
        out["bake"] = bake.bench_bake(args.model, runs=args.runs or 200)
    if args.what in ("fidelity", "all"):
        from ..bench import fidelity
        out["fidelity"] = fidelity.bench_fidelity([existing_file(p) for p in args.bvh] if args.bvh else None,
                                                  acc_lowpass=args.acc_lowpass)
    if args.what in ("train", "all"):
        from ..bench import train
        out["train"] = train.bench_train(steps=args.runs or 20, threads=tuple(args.threads), data=args.data,
                                         batch=args.batch, baseline=args.baseline)
        if args.what == "train" and args.json:   # the headline figures at the top level too, as tick's
            out.update({k: out["train"][k] for k in ("windows_per_s", "threads", "fixed_batch")})
    if args.what == "robustness":   # not part of `all`: a quarter of an hour of CPU
        from ..bench import robustness
        out["robustness"] = robustness.bench_robustness(
            [existing_file(p) for p in args.bvh] if args.bvh else None, model=args.model, quick=args.quick,
            drift_seconds=args.drift_seconds, only=args.only,
            progress=lambda line: print(line, file=sys.stderr, flush=True))
        if not args.json:
            print(robustness.table(out["robustness"]))
        return out
    if not args.json:
        _print(out)
    return out


def _print(out):
    for name, figures in out.items():
        print(f"[{name}]")
        for key, value in figures.items():
            if isinstance(value, list) and all(isinstance(row, dict) for row in value):
                for row in value:
                    print("  " + "  ".join(f"{k}={v}" for k, v in row.items()))
            else:
                print(f"  {key}: {value}")
