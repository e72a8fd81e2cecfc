"""torch.jit.trace for the small fixed-shape kernels of inference: checked against the function
itself, and kept once per process (the live tick's network, output steps and root motion)."""
import warnings

import torch


def traced(fn, examples):
    """fn traced once (torch.jit.trace) for the shapes of ``examples`` (a list of argument
    tuples), or fn itself where the trace fails or differs from it on any example: (callable,
    traced or not). At batch 1 most of a call is Python dispatching small ops; the trace runs
    the same ops from one graph (docs/benchmarks.md). Every branch in these forms depends on
    shapes and the checkpoint's settings, fixed for a predictor, never on values."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # trace is marked deprecated; shape tests warn as constants
        try:
            graph = torch.jit.trace(fn, examples[0], check_trace=False)
            for args in examples + examples[:1]:   # the last call runs the optimised graph
                for a, b in zip(fn(*args), graph(*args), strict=True):
                    if not torch.allclose(a, b, atol=1e-5, rtol=1e-5):
                        return fn, False
        except Exception:   # an optimisation only: any failure (or a torch without jit) runs fn itself
            return fn, False
    return graph, True


_ONCE = {}


def traced_once(fn, example):
    """``traced(fn, [example()])``, built on first use and kept for the process: the small pure
    kernels live runs every tick (build it where the tracker is made, not on a live tick)."""
    if fn not in _ONCE:
        _ONCE[fn] = traced(fn, [example()])[0]
    return _ONCE[fn]
