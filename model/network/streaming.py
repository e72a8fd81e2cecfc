"""Frame-by-frame inference for live use: the model on a sliding window.

Both predictors pass their outputs through the model's causal output filter
(smoothing.OutputFilter, alpha from the checkpoint), the one eval applies too.
"""
import torch

from ..base import accfilter, skeleton, stillness
from ..base.constants import WINDOW
from ..base.dataset import ACC
from ..output.smoothing import OutputFilter


class StreamingPredictor:
    """Feeds one IMU frame at a time to a window model.

    The window lives in a ring buffer stored twice over (2·S rows, each frame
    written at i and i + S), so the last S frames are always one contiguous
    slice: no allocation or copy per frame. Output equals the model run
    offline on the same window, because it is the same call on the same values.
    Puts the model in eval mode.
    """

    def __init__(self, model, frames=WINDOW):
        if frames != model.frames:
            raise ValueError(f"model takes {model.frames}-frame windows, not {frames}")
        self.model = model.eval()
        self.frames = frames
        p = next(model.parameters())
        self.buffer = torch.zeros(2 * frames, model.sensors, model.features, dtype=p.dtype, device=p.device)
        self.reset()

    def reset(self):
        """Forget all frames (a new take or a lost connection)."""
        self.count = 0
        self.pos = 0
        self.elapsed = 0   # frames in since the last output (the aligned filter's shift)
        self.filter = OutputFilter.of(self.model)
        # the model's input filter on accelerations, sample by sample as offline over a clip
        hz = getattr(self.model, "acc_lowpass", 0.0)   # a bare network has no input steps
        self.acc = accfilter.Stream(hz) if hz else None

    def _check(self, frame):
        if tuple(frame.shape) != tuple(self.buffer.shape[1:]):
            raise ValueError(f"frame shape {tuple(frame.shape)}, expected {tuple(self.buffer.shape[1:])}")

    def append(self, frame):
        """Add one [N, F] frame to the window without running the model (a backlog)."""
        self._check(frame)
        if self.acc is not None:
            frame = frame.clone()
            frame[:, ACC] = self.acc(frame[:, ACC]).to(frame.dtype)
        self._store(frame)

    def _store(self, frame):
        s = self.frames
        with torch.inference_mode():
            self.buffer[self.pos].copy_(frame)
            self.buffer[self.pos + s].copy_(frame)
        self.pos = (self.pos + 1) % s
        self.count = min(self.count + 1, s)
        self.elapsed += 1

    def _filtered(self, out):
        n, self.elapsed = self.elapsed, 0
        return self.filter(out, n)

    def push(self, frame):
        """Add one [N, F] frame; None until S frames are in, then [1 + future, J, 6]."""
        self.append(frame)
        if self.count < self.frames:
            return None
        s = self.frames
        with torch.inference_mode():
            return self._filtered(self.model(self.buffer[self.pos:self.pos + s].unsqueeze(0))[0])


class FastStreamingPredictor(StreamingPredictor):
    """StreamingPredictor's outputs (within float rounding) with the folded network
    (fastnet.FastPoseModel) and incremental input: each frame is normalised, split by
    heading and projected through the first block's sequential weights once, when it
    arrives (fastnet.FrameCache); per tick only the window-wide work remains, and that runs
    as one traced graph (tracing.traced; ``traced`` says whether it does).

    Falls back to normalising the whole window per tick (still the folded network, not
    traced) when the model's normalisation is not the heading one FrameCache reproduces.
    """

    def __init__(self, model, frames=None, imu="fp32", trace=True):
        from ..base.tracing import traced
        from .fastnet import FastPoseModel, FrameCache
        super().__init__(model, frames or model.frames)
        self.fast = FastPoseModel(model, imu=imu)
        self.future = self.fast.future
        self.incremental = FrameCache.exact(model)
        self.cache = FrameCache(self.fast) if self.incremental else None
        width = self.cache.parts(torch.zeros(model.sensors, model.features)).shape[1] if self.cache else 0
        self.parts = torch.zeros(2 * self.frames, 3, width)
        # The output steps in their live forms (LiveSteps), where the model's are PoseModel's own.
        self.steps = LiveSteps.of(model, self.future) if self.cache is not None else None
        self.probe = None   # a stage clock (addon/bench/tick.py) or None
        self.tick, self.traced = self._tick, False
        if self.cache is not None and trace:
            self.tick, self.traced = traced(self._tick, [self._example(seed) for seed in (0, 1)])

    def _example(self, seed):
        """(parts, raw) of a random window with proper rotations: what a tick reads."""
        from ..base.rotations import quat_to_matrix
        g = torch.Generator().manual_seed(seed)
        s, n, f = self.frames, self.fast.sensors, self.fast.features
        raw = torch.randn(s, n, f, generator=g)
        q = torch.nn.functional.normalize(torch.randn(s, n, 4, generator=g), dim=-1)
        raw[..., :9] = quat_to_matrix(q.double()).float().reshape(s, n, 9)
        with torch.inference_mode():
            return torch.stack([self.cache.parts(fr) for fr in raw]), raw

    def _tick(self, parts, raw):
        """The window-wide work of one tick: parts [S, 3, ·] cached per frame, raw [S, N, F]."""
        c = self.cache
        coef, h = c.coefficients(raw[-1])
        mixed = torch.matmul(coef, parts)        # [S, N·F + 3d]
        z = mixed[:, :c.width].reshape(self.frames, self.fast.sensors, -1)
        return self.fast.outputs(z, h, mixed[:, c.width:] + c.pe_proj, raw, steps=self.steps is None)

    def _store(self, frame):
        pos = self.pos
        super()._store(frame)
        if self.cache is not None:
            with torch.inference_mode():
                p = self.cache.parts(frame)
                self.parts[pos].copy_(p)
                self.parts[pos + self.frames].copy_(p)

    def push(self, frame):
        self.append(frame)
        if self.count < self.frames:
            return None
        s, lo = self.frames, self.pos
        with torch.inference_mode():
            raw = self.buffer[lo:lo + s]
            if self.cache is None:
                z, h = self.model.normalise(raw.unsqueeze(0))
                out = self.fast.outputs(z[0], None if h is None else h[0], raw=raw)
            else:
                out = self.tick(self.parts[lo:lo + s], raw)
            if len(out) == 3:
                self.root_out = out[1:]
            pose, probe = out[0], self.probe
            if probe is not None:
                probe.mark("network")
            if self.cache is not None and self.steps is not None:
                pose = self.steps(pose, raw, probe)
            pose = self._filtered(pose)
            if probe is not None:
                probe.mark("filter")
            return pose


class LiveSteps:
    """PoseModel._output's steps (sensed, anchor, still hold, knee hinge) for one window's output [1 + future,
    J, 6] in the world frame: the sensed step as sensed.LiveSensed, the anchor's weights made
    once, the hinge as a traced graph. ``of(model)`` is None where the model's output steps are
    not PoseModel's own (they then run inside the network's graph, as before)."""

    def __init__(self, model, future):
        from ..base.tracing import traced
        from ..output import hinge, sensed
        from ..output.smoothing import anchor_weights
        self.sensed = sensed.LiveSensed(model.sites, model.sensed, model.spread, future) \
            if model.sensed != "off" else None
        self.anchor = anchor_weights(1 + future, model.anchor) if model.anchor else None
        self.hinge = None
        if model.knee_hinge:
            joints = model.config.get("joints", len(skeleton.JOINTS))
            x = torch.randn(1 + future, joints, 6, generator=torch.Generator().manual_seed(0))
            self.hinge = traced(lambda y: (hinge.knees_sixd(y),), [(x,)])[0]

    @classmethod
    def of(cls, model, future):
        from .posemodel import PoseModel
        if type(model)._output is not PoseModel._output:
            return None
        return cls(model, future)

    def __call__(self, pose, raw, probe=None):
        """pose [1 + future, J, 6] (a new tensor: changed in place), raw [S, N, F] the raw window."""
        if self.sensed is not None:
            pose = self.sensed(pose, raw[-1])
        if probe is not None:
            probe.mark("sensed")
        if self.anchor is not None:
            cur = pose[:1]
            pose[1:].sub_(cur).mul_(self.anchor).add_(cur)   # y0 + b (y - y0), as smoothing.anchor
        if bool(stillness.at_rest(raw[-stillness.HOLD:]).all()):   # smoothing.hold_still
            pose[1:] = pose[:1]
        if probe is not None:
            probe.mark("anchor")
        if self.hinge is not None:
            pose = self.hinge(pose)[0]
        if probe is not None:
            probe.mark("hinge")
        return pose
