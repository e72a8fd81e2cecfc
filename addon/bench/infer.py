"""`dualpose bench infer`: every architecture at batch 1 on 2 threads, against the machine's matmul peak.

Each row's ``peak_pct`` is its nominal FLOPs (networks.count_flops: the paper's Q, K, V
products, attention and feed-forward, whatever a variant skips) per second as a percentage
of a 1024x1024 fp32 matmul on the same threads, measured before and after the models in the
same run (their mean). The ``fast`` rows are model/network/fastnet.py's inference forms of DA-1 and
DA-3 at the default width (folded, pruned to what the head reads; ``int8``: the IMU branch's
weights in int8; ``live-tick``: what live runs per tick, that network from the per-frame cache
traced into one graph, streaming.FastStreamingPredictor); the ``bundled`` rows are the bundled
checkpoint's own network in those forms, root branch included and output steps off.
"""
import time


def _peak(threads):
    import torch
    torch.set_num_threads(threads)
    a = torch.randn(1024, 1024)
    for _ in range(3):
        a @ a
    t0 = time.perf_counter()
    for _ in range(10):
        a @ a
    return 2 * 1024 ** 3 * 10 / (time.perf_counter() - t0) / 1e9


class _Tick:
    """A FastStreamingPredictor's traced tick, timed like a model (on its own example window)."""

    training = False

    def __init__(self, predictor):
        self.predictor, self.args = predictor, predictor._example(0)
        self.frames, self.features = predictor.frames, predictor.fast.features

    def eval(self):
        return self

    def train(self, mode=True):
        return self

    def __call__(self, x):
        return self.predictor.tick(*self.args)


def bench_infer(runs, threads=2):
    """Median ms at batch 1 on `threads` threads for every architecture, with FLOPs and the ratio
    to the machine's matmul peak."""
    import torch

    from ...model.base import skeleton
    from ...model.network import checkpoint, networks, timing
    from ...model.network.fastnet import FastPoseModel
    from ...model.network.posemodel import PoseModel
    from ...model.network.streaming import FastStreamingPredictor
    from ..core import paths
    before = _peak(threads)
    rows = []
    variants = [(a, n, None) for a, n in (("birnn", 2), ("seq", 1), ("seq", 3), ("seq", 6), ("dual", 1), ("dual", 3),
                                           ("dual", 6))]
    variants += [("dual", n, fast) for n in (1, 3) for fast in ("fp32", "int8", "live-tick")]
    variants += [("bundled", None, "fp32"), ("bundled", None, "live-tick")]
    for arch, layers, fast in variants:
        torch.manual_seed(0)
        if arch == "bundled":
            model, _ = checkpoint.load(paths.bundled("dualpose.pt"))
            model.sensed, model.anchor, model.knee_hinge = "off", 0.0, False   # the network alone
            arch, layers = model.config["arch"], model.config["layers"]
            variant = f"bundled-{fast}" if fast == "live-tick" else f"bundled-fast-{fast}"
        else:
            cfg = networks.model_config(arch=arch, layers=layers if arch != "birnn" else 1)
            model = PoseModel(cfg, skeleton.layout(6)).eval()
            variant = (fast if fast == "live-tick" else f"fast-{fast}") if fast else "plain"
        cost = networks.count_flops(model.net, 6)
        if fast == "live-tick":
            model = _Tick(FastStreamingPredictor(model))
        elif fast:
            model = FastPoseModel(model, imu=fast)
        t = timing.benchmark_inference(model, 6, runs=runs, threads=threads)
        rows.append({"arch": arch, "layers": layers, "variant": variant,
                     "median_ms": round(t["median_ms"], 3), "p90_ms": round(t["p90_ms"], 3),
                     "mflops": round(cost["flops"] / 1e6, 1), "params": cost["params"],
                     "gflops_per_s": round(cost["flops"] / t["median_ms"] / 1e6, 1)})
    after = _peak(threads)
    peak = (before + after) / 2
    for r in rows:
        r["peak_pct"] = round(100 * r["gflops_per_s"] / peak, 1)
    return {"threads": threads, "models": rows, "matmul_peak_gflops": round(peak, 1),
            "matmul_peak_before_after": [round(before, 1), round(after, 1)]}
