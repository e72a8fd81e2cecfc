"""The deployable model: input normalisation + network + output in the world frame.

Raw IMU windows go in (as synthesis and live produce them); local 6D rotations
come out with the root orientation in the world frame, so bake, live and eval
share one call.
"""
import torch
from torch import nn

from ..base.heading import to_heading_frame, to_root_frame
from ..output import hinge, sensed, smoothing
from ..synthesis import imu
from . import networks


class PoseModel(nn.Module):
    def __init__(self, config, sites, mean=None, std=None, heading=True):
        super().__init__()
        # heading: True (inputs in the pelvis heading), "root" (root-relative, heading.to_root_frame), False.
        self.config, self.sites = dict(config), list(sites)
        self.use_heading = heading if heading == "root" else bool(heading)
        self.net = networks.build_model(config)
        n, f = config["sensors"], config["features"]
        self.sensors, self.frames, self.features = n, config["frames"], f
        self.register_buffer("mean", torch.zeros(n, f) if mean is None else mean.float())
        self.register_buffer("std", torch.ones(n, f) if std is None else std.float())
        self.pelvis = self.sites.index("pelvis") if "pelvis" in self.sites else 0
        # Input accelerations' causal low-pass (model/base/accfilter.py), offline over a clip, live per sample.
        self.acc_lowpass = float(config.get("acc_lowpass_hz") or 0.0)
        # The IMU recipe its training data was synthesized with (model/synthesis/imu.py); checkpoint.load sets it.
        self.synthesis = dict(imu.RECIPE)
        # Output post-steps (model/output/sensed.py, smoothing, model/output/hinge.py); checkpoint.load sets them.
        self.sensed, self.smooth, self.anchor, self.knee_hinge = "off", 1.0, 0.0, False
        self.spread = False   # sensed.SPREAD: the head's and forearms' corrections shared up their chains
        self.smooth_aligned = False
        self.max_step = 0.0   # smoothing.step's cap

    def normalise(self, x):
        h = None
        if self.use_heading == "root":
            x, h = to_root_frame(x, self.pelvis)
        elif self.use_heading:
            x, h = to_heading_frame(x, self.pelvis)
        return (x - self.mean) / self.std, h

    @property
    def has_root(self):
        """True when the network has the root-motion heads (config "root")."""
        return getattr(self.net, "root_head", None) is not None

    def forward(self, x, root=False):
        """x [B, 50, N, 15] raw -> [B, 31, J, 6]; root=True (a model with the heads): the tuple
        of ``forward_root`` (one call, so DDP sees it)."""
        z, h = self.normalise(x)
        if not root:
            return self._output(self.net(z), h, x)
        pose, out = self.net.forward_root(z)
        return self._output(pose, h, x), torch.sigmoid(out[..., :2]), out[..., 2:]

    def _output(self, out, h, x):
        """World-frame root, the sensed segments set to what the sensors measure, the forecast
        anchored to the current frame (smoothing.anchor) and held at rest while the body is
        (smoothing.hold_still), then the knees made hinges (model/output/hinge.py)."""
        out = sensed.impose_sixd(self._unhead(out, h), x, self.sites, self.sensed, self.spread)
        out = smoothing.hold_still(smoothing.anchor(out, self.anchor), x)
        return hinge.knees_sixd(out) if self.knee_hinge else out

    def forward_root(self, x):
        """x raw -> (pose [B, 31, J, 6], contact probabilities [B, 31, 2], root velocity
        [B, 31, 3] m/s in each frame's heading frame). Only for a model with the heads."""
        return self(x, root=True)

    def _unhead(self, out, h):
        if h is None:
            return out
        # Turning the two 6D vectors by H turns their Gram-Schmidt frame by H: one small matmul.
        b, t = out.shape[:2]
        root = (out[:, :, 0].reshape(b, t, 2, 3) @ h.transpose(-1, -2)[:, None]).reshape(b, t, 1, 6)
        return torch.cat((root, out[:, :, 1:]), 2)


def feature_stats(windows, sites, heading=True, sample=4096, seed=0):
    """Per-sensor, per-feature mean and std of normalised inputs over training windows."""
    g = torch.Generator().manual_seed(seed)
    ids = torch.randperm(len(windows), generator=g)[:sample].tolist()
    x = windows.batch(ids)[0]
    pelvis = sites.index("pelvis") if "pelvis" in sites else 0
    if heading == "root":
        x, _ = to_root_frame(x, pelvis)
    elif heading:
        x, _ = to_heading_frame(x, pelvis)
    flat = x.reshape(-1, x.shape[2], x.shape[3])
    return flat.mean(0), flat.std(0).clamp(min=1e-3)
