"""CPU inference timing at batch 1, for the docs and the CLI."""
import statistics
import time

import torch

from ..base.stats import nearest_rank


def benchmark_inference(model, sensors, runs=200, threads=2, warmup=30):
    """Median and 90th-percentile ms of one forward on a random window.

    Uses `threads` intra-op threads (restored afterwards) and inference mode.
    """
    x = torch.randn(1, model.frames, sensors, model.features)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    was_training = model.training
    model.eval()
    times = []
    try:
        with torch.inference_mode():
            for _ in range(warmup):
                model(x)
            for _ in range(runs):
                t0 = time.perf_counter()
                model(x)
                times.append((time.perf_counter() - t0) * 1e3)
    finally:
        torch.set_num_threads(before)
        model.train(was_training)
    return {
        "median_ms": statistics.median(times),
        "p90_ms": nearest_rank(times, 90),
        "threads": threads,
    }
