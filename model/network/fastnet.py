"""Inference-only forms of a trained PoseModel: the same outputs with less work per call.

Nothing here is trained or saved: ``FastPoseModel(pose_model)`` reads the weights of a
loaded checkpoint (networks.PoseNet keeps its module and parameter names) and folds them:

- **fused, folded projections.** Each branch's Q Kᵀ = I (W_Q W_Kᵀ) Iᵀ, so one
  ``[d, 2d]`` matmul gives both the folded query and V (networks.SelfAttention does this
  too, behind a cache); the folds are made once here, contiguous, in the layout MKL likes.
- **batch-1 shapes.** No batch axis inside: ``[S, d]`` and ``[N, S·F]`` matrices, so every
  reshape is a view and the one transpose per block (IMU tokens) is a small copy.
- **only what the head reads.** The head reads the last ``tail`` frames of the last block.
  Everything after the attention is per frame, so that block computes its sequential
  queries, its IMU branch's V columns, its norms and its feed-forward for those frames only
  (the keys and the attention weights still see the whole window). Exact: same maths.
- **incremental input** (``FrameCache``, used by streaming.FastStreamingPredictor): the
  heading normalisation is linear in (cos, sin) of the newest pelvis heading, so each frame
  is normalised once into three parts and the window is one small matmul with (c, s, 1);
  the first block's sequential projection (I + PE) W is linear too and is cached per frame
  the same way. Where the maths does not allow it: the IMU branch's projection multiplies
  each frame by the weight rows of its *position* in the window, which moves every tick, so
  an old frame's product cannot be reused (caching it for all 50 positions costs exactly
  the full product); and every later block's input depends on attention over the whole
  window, the newest frame included, so nothing after block 1's projections is reusable.

``imu="bf16"`` stores the IMU branch's folded weights in bf16; ``imu="int8"`` quantizes
them per output channel and runs them through torch's dynamic int8 linear (activations
quantized per call). Those are the 3.4 M of the net's 5.7 M weights read on every call; their
speed and accuracy are measured in docs/benchmarks.md.
"""
import copy
import warnings

import torch
import torch.nn.functional as fn

from ..base.constants import FUTURE
from ..base.dataset import ACC, ROT
from ..base.heading import heading
from . import networks

IMU_MODES = ("fp32", "bf16", "int8")


class _Int8:
    """x [M, K] @ W [K, N] with W per-channel int8 (torch.ops.quantized.linear_dynamic)."""

    def __init__(self, w):
        wt = w.T.contiguous()
        scale = (wt.abs().amax(1) / 127.0).clamp(min=1e-12).double()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # quantized tensor creation is marked deprecated in 2.15
            q = torch.quantize_per_channel(wt, scale, torch.zeros(wt.shape[0], dtype=torch.long), 0, torch.qint8)
            self.packed = torch.ops.quantized.linear_prepack(q, None)
        self.dtype = torch.int8

    def __rmatmul__(self, x):
        return torch.ops.quantized.linear_dynamic(x, self.packed, False)


def _cast(w, mode):
    if mode == "int8":
        return _Int8(w)
    return w.to(torch.bfloat16) if mode == "bf16" else w


def _fold(att):
    w = att.qkv.detach()
    wq, wk, wv = w.chunk(3, dim=1)
    return (wq @ wk.T).contiguous(), wv.contiguous()


class _Block:
    def __init__(self, blk, last, tail):
        self.dual = isinstance(blk, networks.DualAttentionBlock)
        s, n, f = blk.shape
        self.shape, self.last, self.tail = (s, n, f), last, tail
        a, v = _fold(blk.seq)
        if last:
            self.seq_a, self.seq_v = a, v
        else:
            self.seq_av = torch.cat((a, v), 1).contiguous()
        if self.dual:
            a, v = _fold(blk.imu)
            if last:  # the IMU output is [N, S·F]: the head reads its last `tail` frames' columns
                self.imu_a, self.imu_v = a, v[:, (s - tail) * f:].contiguous()
            else:
                self.imu_av = torch.cat((a, v), 1).contiguous()
            self.norm = (blk.norm.weight.detach(), blk.norm.bias.detach(), blk.norm.eps)
        else:
            self.norm = (blk.norm.weight.detach(), blk.norm.bias.detach(), blk.norm.eps)
        ff = blk.ffn
        self.up_w, self.up_b = ff.up.weight.detach().T.contiguous(), ff.up.bias.detach()
        self.down_w, self.down_b = ff.down.weight.detach().T.contiguous(), ff.down.bias.detach()
        self.ffn_norm = (ff.norm.weight.detach(), ff.norm.bias.detach(), ff.norm.eps)
        self.width = n * f

    def cast(self, mode):
        for name in ("imu_av", "imu_a", "imu_v"):
            if hasattr(self, name):
                setattr(self, name, _cast(getattr(self, name), mode))
        return self

    def __call__(self, xs, xi, seq_qv=None):
        """xs [S, N·F] sequential input, xi [N, S·F] IMU input (None: from xs);
        seq_qv: a precomputed xs @ [A|V] (block 1, incremental). Returns [S or tail, N·F]."""
        s, n, f = self.shape
        d = self.width
        t = self.tail if self.last else s
        if self.last and seq_qv is not None:
            q, v = seq_qv[-t:, :d], seq_qv[:, d:]
        elif self.last:
            q = xs[-t:] @ self.seq_a
            v = xs @ self.seq_v
        else:
            qv = seq_qv if seq_qv is not None else xs @ self.seq_av
            q, v = qv[:, :d], qv[:, d:]
        a = xs[-t:] + fn.scaled_dot_product_attention(q[None], xs[None], v[None])[0]
        if self.dual:
            if xi is None:
                xi = xs.view(s, n, f).transpose(0, 1).reshape(n, s * f)
            wdt = self.imu_a.dtype if self.last else self.imu_av.dtype
            xw = xi.to(wdt) if wdt == torch.bfloat16 else xi
            if self.last:
                qi, vi = (xw @ self.imu_a).to(xi.dtype), (xw @ self.imu_v).to(xi.dtype)
            else:
                qv = (xw @ self.imu_av).to(xi.dtype)
                qi, vi = qv[:, :s * f], qv[:, s * f:]
            i = xi[:, (s - t) * f:] + fn.scaled_dot_product_attention(qi[None], xi[None], vi[None])[0]
            h = a.view(t, n, f) + i.view(n, t, f).transpose(0, 1)
            h = fn.layer_norm(h.reshape(t, d), (d,), *self.norm)
        else:
            h = fn.layer_norm(a, (d,), *self.norm)
        u = torch.addmm(self.up_b, h, self.up_w).relu_()
        return fn.layer_norm(torch.addmm(self.down_b, u, self.down_w).add_(h), (d,), *self.ffn_norm)


class _RootBranch:
    """networks.RootBranch at batch 1, time-major ([frames, channels]): each strided temporal
    convolution is one matmul over the frames' unfolded neighbourhoods (torch's conv1d takes a
    slow path at these sizes); fc1's columns are permuted once to read the time-major rows."""

    def __init__(self, branch):
        self.embed = (branch.embed.weight.detach().T.contiguous(), branch.embed.bias.detach())
        self.convs = []
        for c in branch.conv:
            out, inp, k = c.weight.shape
            self.convs.append((c.weight.detach().reshape(out, inp * k).T.contiguous(), c.bias.detach(),
                               k, c.stride[0], c.padding[0]))
        w = branch.fc1.weight.detach()
        steps = branch.steps[-1]
        w = w.reshape(w.shape[0], -1, steps).transpose(1, 2).reshape(w.shape[0], -1)
        self.fc1 = (w.T.contiguous(), branch.fc1.bias.detach())
        self.fc2 = (branch.fc2.weight.detach().T.contiguous(), branch.fc2.bias.detach())
        self.frames, self.out = branch.frames, branch.OUT

    def __call__(self, z):   # [S, N, F] normalised window -> [1 + future, 5]
        h = fn.gelu(torch.addmm(self.embed[1], z.reshape(z.shape[0], -1), self.embed[0]))
        for w, b, k, stride, pad in self.convs:
            cols = fn.pad(h, (0, 0, pad, pad)).unfold(0, k, stride)   # [T', C, k]: index c·k + j, as w
            h = fn.gelu(torch.addmm(b, cols.reshape(cols.shape[0], -1), w))
        h = fn.gelu(torch.addmm(self.fc1[1], h.reshape(1, -1), self.fc1[0]))
        return torch.addmm(self.fc2[1], h, self.fc2[0]).view(self.frames, self.out)


class FastPoseModel:
    """Callable like PoseModel (raw windows [B, S, N, F] in, [B, 1 + future, J, 6] out), batch
    rows one at a time; ``window(z, h)`` is the batch-1 core on a normalised window."""

    training = False

    def __init__(self, model, imu="fp32"):
        if imu not in IMU_MODES:
            raise ValueError(f"imu must be one of {IMU_MODES}, not {imu!r}")
        net = model.net
        if not isinstance(net, networks.PoseNet):
            raise TypeError(f"FastPoseModel folds attention nets, not {type(net).__name__}")
        self.model = model
        self.sites, self.config = model.sites, model.config
        self.sensors, self.frames, self.features = model.sensors, model.frames, model.features
        self.future = model.config.get("future", FUTURE)
        head = net.head
        self.tail = head.tail
        with torch.no_grad():
            self.blocks = [_Block(b, k == len(net.blocks) - 1, self.tail).cast(imu)
                           for k, b in enumerate(net.blocks)]
            self.pe = net.pe.pe.reshape(self.frames, -1).contiguous()
        # Own copies without gradients: they read the last `tail` frames, and a trace (traced())
        # may only take weights that need no gradient as its constants.
        root = getattr(net, "root_head", None)
        self.root_from_input = getattr(net, "root_from_input", False)   # RootBranch: the window itself
        self.head = copy.deepcopy(head).requires_grad_(False)
        if root is not None:
            with torch.no_grad():
                root = _RootBranch(root) if self.root_from_input else copy.deepcopy(root).requires_grad_(False)
        self.root_head = root
        self.imu = imu
        self.root_out = None  # (contact [1 + future, 2], velocity [1 + future, 3]) with the root heads

    def __getattr__(self, name):  # the rest (smooth, sensed, has_root, ...) is the PoseModel's
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)

    def parameters(self):  # StreamingPredictor reads the dtype/device from here
        return self.model.parameters()

    def eval(self):
        return self

    def train(self, mode=True):  # inference only: evaluate() and the benchmarks call this
        if mode:
            raise RuntimeError("FastPoseModel is inference-only: train the PoseModel")
        return self

    def macs(self):
        return self.model.net.macs()

    def outputs(self, z, h=None, seq_qv=None, raw=None, steps=True):
        """z [S, N, F] normalised, h [3, 3] heading or None, raw [S, N, F] the window before
        normalisation (the model's output step may read it) -> (pose [1 + future, J, 6],) plus,
        with the root heads, contact probabilities [1 + future, 2] and velocity [1 + future, 3].
        steps=False: the pose in the world frame before the model's output steps (live runs its
        own forms of them: streaming.LiveSteps)."""
        s = self.frames
        zf = z.reshape(s, -1)
        xs = zf + self.pe
        first = self.blocks[0]
        xi = z.transpose(0, 1).reshape(self.sensors, -1) if first.dual else None
        x = first(xs, xi, seq_qv)
        for blk in self.blocks[1:]:
            x = blk(x, None)
        x = x[-self.tail:].unsqueeze(0)
        out = self.head(x)
        hb = None if h is None else h.unsqueeze(0)
        finish = getattr(self.model, "_output", None) if steps else None
        if finish is not None:
            pose = finish(out, hb, None if raw is None else raw.unsqueeze(0))[0]
        else:
            pose = self.model._unhead(out, hb)[0] if hb is not None else out[0]
        if self.root_head is None:
            return (pose,)
        r = self.root_head(z) if self.root_from_input else self.root_head(x)[0]   # as PoseModel.forward_root
        return pose, torch.sigmoid(r[:, :2]), r[:, 2:]

    def window(self, z, h=None, seq_qv=None, raw=None):
        """``outputs``' pose; the root heads' outputs go to ``root_out``."""
        out = self.outputs(z, h, seq_qv, raw)
        if len(out) == 3:
            self.root_out = out[1:]
        return out[0]

    def __call__(self, x):
        with torch.no_grad():  # not inference_mode: evaluate() post-processes the outputs in place
            z, h = self.model.normalise(x)
            return torch.stack([self.window(z[b], None if h is None else h[b], raw=x[b]) for b in range(x.shape[0])])


class FrameCache:
    """Per-frame parts of the normalised window (see the module docstring): for a raw frame x,
    z(x) = c·U(x) + s·V(x) + W(x) exactly, with (c, s) the newest pelvis heading, and the
    first block's folded sequential projection (z + PE) [A|V] likewise, plus a constant PE part.

    ``exact(model)`` says whether the model's own ``normalise`` is this one (the heading
    normalisation of heading.to_heading_frame followed by (x - mean) / std); the streaming
    predictor falls back to a full normalise per tick when it is not.
    """

    def __init__(self, fast):
        m = fast.model
        f = m.features
        self.fast, self.pelvis, self.heading = fast, m.pelvis, m.use_heading
        eye = torch.eye(f)
        u, v, w = torch.zeros(f, f), torch.zeros(f, f), torch.zeros(f, f)
        rows = [(ROT.start + 3 * r, 3) for r in range(3)] + [(ACC.start + k, 1) for k in range(3)]
        # H^T turns row 0 into c·r0 + s·r1 and row 1 into -s·r0 + c·r1 (rotation rows and acc axes alike)
        (r0, n), (r1, _), (r2, _) = rows[:3]
        (a0, _), (a1, _), (a2, _) = rows[3:]
        for lo0, lo1, k in ((r0, r1, n), (a0, a1, 1)):
            for j in range(k):
                u[lo0 + j, lo0 + j] = 1.0
                u[lo1 + j, lo1 + j] = 1.0
                v[lo1 + j, lo0 + j] = 1.0     # row0' gets + s·r1
                v[lo0 + j, lo1 + j] = -1.0    # row1' gets - s·r0
        for lo, k in ((r2, n), (a2, 1), (ACC.stop, f - ACC.stop)):
            for j in range(k):
                w[lo + j, lo + j] = 1.0
        if not self.heading:
            u.zero_(), v.zero_()
            w = eye
        # x [N, F] @ M [F, 3F] -> [N, 3F]; divided by std (and the mean taken off the constant part)
        self.mix = torch.cat((u, v, w), 1)
        std = m.std.detach().float()
        self.scale = torch.cat((std, std, std), 1).reciprocal()
        self.shift = torch.cat((torch.zeros_like(std), torch.zeros_like(std), m.mean.detach().float() / std), 1)
        first = fast.blocks[0]
        self.proj = first.seq_av if not first.last else torch.cat((first.seq_a, first.seq_v), 1)
        self.pe_proj = fast.pe @ self.proj  # [S, 3d]
        self.width = m.sensors * f

    def parts(self, frame):
        """[3, N·F + 3d]: (U, V, W) of one raw frame and their first-block projections."""
        n = self.fast.sensors
        p = (frame.float() @ self.mix).mul_(self.scale).sub_(self.shift)  # [N, 3F]
        p = p.view(n, 3, -1).transpose(0, 1).reshape(3, -1)                # [3, N·F]
        return torch.cat((p, p @ self.proj), 1)

    def coefficients(self, frame):
        """(c, s, 1) of a raw frame's pelvis heading (its newest frame), and H [3, 3]."""
        if not self.heading:
            return torch.tensor([0.0, 0.0, 1.0]), None
        h = heading(frame[self.pelvis, ROT].float().reshape(3, 3))
        return torch.stack((h[0, 0], h[1, 0], h[2, 2])), h

    @staticmethod
    def exact(model, tol=1e-4):
        """Does ``model.normalise`` equal the decomposition (checked on a random window)?"""
        if type(model).normalise is not _POSE_NORMALISE:
            return False
        g = torch.Generator().manual_seed(0)
        x = torch.randn(1, model.frames, model.sensors, model.features, generator=g)
        fast = FastPoseModel(model)
        cache = FrameCache(fast)
        with torch.inference_mode():
            z, _ = model.normalise(x)
            coef, _ = cache.coefficients(x[0, -1])
            parts = torch.stack([cache.parts(fr) for fr in x[0]])       # [S, 3, N·F + 3d]
            got = (coef @ parts)[:, :cache.width].reshape_as(z[0])
        return bool(torch.allclose(got, z[0], atol=tol, rtol=tol))


def _pose_normalise():
    from .posemodel import PoseModel
    return PoseModel.normalise


_POSE_NORMALISE = _pose_normalise()
