"""How physical an IMU signal is: statistics to hold synthetic streams against a real log.

Per sensor: median and p95 of the gravity-free acceleration magnitude |a| (m/s^2) and of
the angular speed |w| (rad/s), and the share of acceleration energy above 10 Hz, which is
where differentiated marker noise lives and a body-worn sensor reads little.
"""
import torch

from ..base.constants import G
from ..base.rotations import quat_to_matrix

HIGH_HZ = 10.0


def free_acceleration(quat, acc_g):
    """Real readings -> world gravity-free acceleration [T, 3] m/s^2: R_IS a_S g - g z."""
    world = (quat_to_matrix(quat) @ (acc_g * G).unsqueeze(-1)).squeeze(-1)
    return world - torch.tensor([0.0, 0.0, G], dtype=world.dtype)


def high_frequency_share(x, fps, cutoff=HIGH_HZ):
    """Fraction of the energy of x [T, 3] (mean removed) above `cutoff` Hz."""
    x = x - x.mean(0)
    power = torch.fft.rfft(x, dim=0).abs().pow(2).sum(-1)
    freq = torch.fft.rfftfreq(x.shape[0], 1.0 / fps)
    return float(power[freq > cutoff].sum() / power.sum().clamp_min(1e-12))


BANDS = (0.0, 2.0, 5.0, 10.0, 20.0)   # Hz: the spectrum as shares of energy from each edge to the next


def band_shares(x, fps, edges=BANDS):
    """Shares of the energy of x [T, 3] (mean removed) in [edge, next edge) Hz, the last up to fps / 2."""
    x = x - x.mean(0)
    power = torch.fft.rfft(x, dim=0).abs().pow(2).sum(-1)
    freq = torch.fft.rfftfreq(x.shape[0], 1.0 / fps)
    total = power.sum().clamp_min(1e-12)
    tops = list(edges[1:]) + [float("inf")]
    return [round(float(power[(freq >= lo) & (freq < hi)].sum() / total), 3) for lo, hi in zip(edges, tops,
                                                                                                strict=True)]


def stats(acc, gyro, fps):
    """{median/p95 |a|, median/p95 |w|, acc energy above 10 Hz} of acc [T, 3] m/s^2
    (world, gravity-free) and gyro [T, 3] rad/s sampled at fps."""
    a = acc.norm(dim=-1).double()
    w = gyro.norm(dim=-1).double()
    return {"acc_median": round(float(a.median()), 3), "acc_p95": round(float(a.quantile(0.95)), 3),
            "gyro_median": round(float(w.median()), 3), "gyro_p95": round(float(w.quantile(0.95)), 3),
            "acc_above_10hz": round(high_frequency_share(acc.double(), fps), 3),
            "acc_bands": band_shares(acc.double(), fps), "fps": round(float(fps), 1)}
