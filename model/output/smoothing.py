"""Output shaping, the same in live mode and in eval: a causal filter over successive outputs,
the forecast's anchor to the current frame, and a body at rest kept at rest."""
import torch

from ..base import stillness
from ..base.rotations import orthonormal_sixd


def anchor(out, frames):
    """Forecast frame k of out [..., 1 + future, J, 6] moved toward the current frame (index 0):
    y_k = y_0 + b_k (y_k - y_0), b_k = 1 - exp(-(k / frames)^2). The network's first forecast
    frames are worse than holding its own current frame (the sensed correction and the
    reconstruction are sharper there), its later ones better; the blend beats both near the
    present and leaves the far forecast as it was. frames = 0: unchanged."""
    if not frames:
        return out
    b = anchor_weights(out.shape[-3], frames, out.dtype, out.device)
    cur = out[..., :1, :, :]
    return torch.cat((cur, cur + b * (out[..., 1:, :, :] - cur)), -3)


def hold_still(out, x):
    """Still in, still out: where every sensor has been at rest for the window's last
    stillness.HOLD frames, the forecast of out [B, 1 + future, J, 6] is its current frame. The
    network saw few long rests in training: on a standing pose held 10 s its forecast walked
    54.5 mm off its own reconstruction by +30 (docs/benchmarks.md, still in, still out).
    x [B, S, N, 15] the raw window. Live: LiveSteps keeps a stillness.Stillness instead."""
    still = stillness.still_windows(x)[:, None, None, None]
    return torch.where(still, out[:, :1].expand_as(out), out)


_WEIGHTS = {}


def anchor_weights(length, frames, dtype=torch.float32, device="cpu"):
    """anchor's b_k [length - 1, 1, 1], made once per shape (they depend on the settings only)."""
    key = (length, float(frames), dtype, str(device))
    if key not in _WEIGHTS:
        k = torch.arange(1, length, dtype=dtype, device=device)
        _WEIGHTS[key] = (1 - torch.exp(-(k / float(frames)) ** 2))[:, None, None]
    return _WEIGHTS[key]


def step(prev, target, alpha, cap=0.0):
    """prev + alpha (target - prev) along the last dim (6D); with a ``cap`` (0: none), each step at
    most that long and the result made a rotation again (orthonormal columns). The network's
    one-frame flips between two poses (a thigh turned 175 deg from one frame to the next on
    HDM05's squats and lying down) then become a turn over several frames: a capped step from
    a rotation toward a far one moves little and, kept on the rotations, never passes through
    the short, degenerate average half-way that Gram-Schmidt would snap. Ordinary motion's
    steps stay below the cap (docs/benchmarks.md, the step cap)."""
    if not cap:
        return prev.mul(1.0 - alpha).add_(target, alpha=alpha)
    out = (target - prev).mul_(alpha)
    return orthonormal_sixd(torch.renorm(out.view(-1, out.shape[-1]), 2, 0, cap).view_as(out).add_(prev))


class OutputFilter:
    """Exponential average of successive outputs [1 + future, J, 6]: y = a x + (1 - a) y, each
    joint's 6D step at most ``cap`` per output (``step``).

    6D vectors average well (Gram-Schmidt re-orthonormalises them), and being causal it adds
    no look-ahead. alpha = 1 passes outputs through unchanged. ``aligned``: each frame is
    averaged with the previous output's frame for the same instant (its forecast ``frames``
    later; the last one held), not with the previous output's frame of the same index, which
    is one frame older: the current frame then blends a new reconstruction with the last
    forecast of now instead of lagging behind (docs/benchmarks.md, output filter).
    """

    def __init__(self, alpha=1.0, aligned=False, cap=0.0):
        self.alpha, self.aligned, self.cap = float(alpha), bool(aligned), float(cap)
        self.state = None

    @classmethod
    def of(cls, model):
        """The filter a model's checkpoint records (alpha, alignment and cap; none for a bare module)."""
        return cls(getattr(model, "smooth", 1.0), getattr(model, "smooth_aligned", False),
                   getattr(model, "max_step", 0.0))

    def reset(self):
        self.state = None

    def __call__(self, out, frames=1):
        """out [1 + future, ...]; frames: how many frames passed since the last output."""
        if (self.alpha >= 1.0 and not self.cap) or self.state is None:
            self.state = out.clone()
            return self.state.clone()
        prev = self.state
        if self.aligned and frames > 0:
            n = min(int(frames), prev.shape[0] - 1)
            prev = torch.cat((prev[n:], prev[-1:].expand(n, *prev.shape[1:])), 0)
        self.state = step(prev, out, self.alpha, self.cap)
        return self.state.clone()
