"""The output filter without its lag, where the whole take is known (bake --range).

Live runs the causal filter (smoothing.OutputFilter): y_t = a x_t + (1 - a) y_{t-1}, which lags
a step by (1 - a) / a frames (1.5 frames, 25 ms, for the bundled a = 0.4; the aligned variant
about 1). Offline, the same exponential runs forward and backward and the two are averaged: a
two-sided kernel a (1 - a)^|k| / 2 beside a on the frame itself, weights summing to 1, symmetric,
so no lag, and as smooth on each side as the live filter is on one. Each pass caps its steps as
the live filter does (smoothing.step)."""
import torch

from .smoothing import step


def smooth(x, alpha, cap=0.0):
    """x [T, ..., 6] -> the zero-phase exponential average along dim 0, each pass's 6D steps at
    most ``cap`` long (alpha >= 1 and no cap: unchanged)."""
    alpha = float(alpha)
    if (alpha >= 1.0 and not cap) or x.shape[0] < 2:
        return x.clone()
    fwd, bwd = torch.empty_like(x), torch.empty_like(x)
    fwd[0], bwd[-1] = x[0], x[-1]
    for t in range(1, x.shape[0]):
        fwd[t] = step(fwd[t - 1], x[t], alpha, cap)
        bwd[-1 - t] = step(bwd[-t], x[-1 - t], alpha, cap)
    return 0.5 * (fwd + bwd)
