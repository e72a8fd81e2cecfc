"""The nearest-rank percentile, one definition for every timing figure (latency, ticks, inference)."""


def nearest_rank(values, p):
    """The p-th percentile (0-100) of ``values``: the sorted sample's element at floor(p/100 n),
    a value that occurred (no interpolation). None when empty."""
    xs = sorted(values)
    return xs[min(len(xs) - 1, int(p / 100 * len(xs)))] if xs else None
