"""Frame-by-frame inference for live use: the model on a sliding window.

Both predictors pass their outputs through the model's causal output filter
(smoothing.OutputFilter, alpha from the checkpoint), the one eval applies too.
"""
import torch

from .smoothing import OutputFilter


class StreamingPredictor:
    """Feeds one IMU frame at a time to a window model.

    The window lives in a ring buffer stored twice over (2·S rows, each frame
    written at i and i + S), so the last S frames are always one contiguous
    slice: no allocation or copy per frame. Output equals the model run
    offline on the same window, because it is the same call on the same values.
    Puts the model in eval mode.
    """

    def __init__(self, model, frames=50):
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

    def _check(self, frame):
        if tuple(frame.shape) != tuple(self.buffer.shape[1:]):
            raise ValueError(f"frame shape {tuple(frame.shape)}, expected {tuple(self.buffer.shape[1:])}")

    def append(self, frame):
        """Add one [N, F] frame to the window without running the model (a backlog)."""
        self._check(frame)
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
    as one traced graph (fastnet.traced; ``traced`` says whether it does).

    Falls back to normalising the whole window per tick (still the folded network, not
    traced) when the model's normalisation is not the heading one FrameCache reproduces.
    """

    def __init__(self, model, frames=None, imu="fp32", trace=True):
        from .fastnet import FastPoseModel, FrameCache, traced
        super().__init__(model, frames or model.frames)
        self.fast = FastPoseModel(model, imu=imu)
        self.future = self.fast.future
        self.incremental = FrameCache.exact(model)
        self.cache = FrameCache(self.fast) if self.incremental else None
        width = self.cache.parts(torch.zeros(model.sensors, model.features)).shape[1] if self.cache else 0
        self.parts = torch.zeros(2 * self.frames, 3, width)
        self.tick, self.traced = self._tick, False
        if self.cache is not None and trace:
            self.tick, self.traced = traced(self._tick, [self._example(seed) for seed in (0, 1)])

    def _example(self, seed):
        """(parts, raw) of a random window with proper rotations: what a tick reads."""
        from .rotations import quat_to_matrix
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
        return self.fast.outputs(z, h, mixed[:, c.width:] + c.pe_proj, raw)

    def append(self, frame):
        pos = self.pos
        super().append(frame)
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
            return self._filtered(out[0])
