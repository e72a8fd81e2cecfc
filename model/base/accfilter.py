"""One causal low-pass on the network's accelerations, the same for synthetic clips and live sensors.

Synthesis low-passes positions and differences over a centred stencil, so a synthetic
acceleration has almost no energy above 10 Hz, where a real sensor's has all of it. With
``acc_lowpass_hz`` in a checkpoint's config, a 2nd-order Butterworth, run forward in time and
started at rest on the first value, is applied to both before the network: to a clip's whole
sequence offline (``sequence``: training, eval, bake) and sample by sample live (``Stream``),
the same recursion in float64, so a replayed clip gives the live path the offline values.
"""
import math

import torch

from .constants import RATE
from .dataset import ACC


def coefficients(hz, fs=RATE):
    """(b0, b1, b2, a1, a2) of the bilinear-transform Butterworth low-pass, unity gain at DC."""
    if not 0.0 < hz < fs / 2:
        raise ValueError(f"acceleration low-pass at {hz} Hz: give 0 < Hz < {fs / 2:g} (the Nyquist rate)")
    k = math.tan(math.pi * hz / fs)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    return b0, 2.0 * b0, b0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm


class Stream:
    """The filter over one stream of samples [..., 3] (every sensor at once), transposed direct form II."""

    def __init__(self, hz, fs=RATE):
        self.c = coefficients(hz, fs)
        self.z = None

    def reset(self):
        self.z = None

    def __call__(self, x):
        b0, b1, b2, a1, a2 = self.c
        x = x.double()
        if self.z is None:   # at rest on the first value: a constant input passes unchanged
            self.z = ((b1 + b2 - a1 - a2) * x, (b2 - a2) * x)
        z1, z2 = self.z
        y = b0 * x + z1
        self.z = (b1 * x - a1 * y + z2, b2 * x - a2 * y)
        return y


def sequence(x, hz, fs=RATE):
    """x [T, ...] filtered along time, from its first sample."""
    stream = Stream(hz, fs)
    return torch.stack([stream(v) for v in x]).to(x.dtype)


def inputs(imu, hz):
    """A clip's IMU [T, N, 15] as the network sees it: accelerations filtered when ``hz`` > 0."""
    if not hz:
        return imu
    out = imu.clone()
    out[..., ACC] = sequence(imu[..., ACC], hz)
    return out
