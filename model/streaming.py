"""Frame-by-frame inference for live use: the model on a sliding window."""
import torch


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

    def push(self, frame):
        """Add one [N, F] frame; None until S frames are in, then [1 + future, J, 6]."""
        if tuple(frame.shape) != tuple(self.buffer.shape[1:]):
            raise ValueError(f"frame shape {tuple(frame.shape)}, expected {tuple(self.buffer.shape[1:])}")
        s = self.frames
        with torch.inference_mode():
            self.buffer[self.pos].copy_(frame)
            self.buffer[self.pos + s].copy_(frame)
            self.pos = (self.pos + 1) % s
            self.count = min(self.count + 1, s)
            if self.count < s:
                return None
            return self.model(self.buffer[self.pos:self.pos + s].unsqueeze(0))[0]
