"""Stacked dual-attention pose network (paper §4), its baselines and helpers.

Every tensor is batch-first. A window is `[B, S, N, F]`: S frames, N IMUs,
F features per IMU. Every model returns `[B, 1 + future, J, 6]`: the 6D
rotation (Zhou et al.) of each joint's local rotation, relative to its parent
(joint 0: the root's global orientation). Index 0 is the window's last frame;
1..future are the frames after it.
"""
import math

import torch
import torch.nn.functional as fn
from torch import nn

from ..base.config import model_config
from ..base.constants import FEATURES, FUTURE, WINDOW
from ..base.skeleton import JOINTS

IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def build_model(config):
    """The network a config (from `model_config` or a checkpoint) describes."""
    config = model_config(**config)
    keys = dict(config)
    arch = keys.pop("arch")
    del keys["acc_lowpass_hz"]   # an input step (model/base/accfilter.py), not the network's
    if arch == "birnn":
        del keys["layers"], keys["ffn"]
        return BiRNN(**keys)
    del keys["rnn"]
    return PoseNet(arch=arch, **keys)


def positional_encoding(frames, width):
    """Sinusoidal encoding [frames, width] of Vaswani et al."""
    pos = torch.arange(frames, dtype=torch.float32)[:, None]
    rate = torch.exp(torch.arange(0, width, 2, dtype=torch.float32) * (-math.log(10000.0) / width))
    pe = torch.zeros(frames, width)
    pe[:, 0::2] = torch.sin(pos * rate)
    pe[:, 1::2] = torch.cos(pos * rate)[:, : width // 2]
    return pe


class PositionalEncoding(nn.Module):
    """Adds the sinusoidal encoding over the S axis of a [B, S, N, F] window.

    The net applies it to the sequential branch's input only (paper §4.4).
    """

    def __init__(self, frames, sensors, features):
        super().__init__()
        pe = positional_encoding(frames, sensors * features).view(frames, sensors, features)
        # Not persistent: it is a pure function of the config, so checkpoints stay small.
        self.register_buffer("pe", pe, persistent=False)

    def forward(self, x):
        return x + self.pe


class SelfAttention(nn.Module):
    """One branch, Eqs. 6-21: I + softmax(Q Kᵀ / √d) V with Q, K, V = I W.

    Single head, d = token width (Eqs. 12-13), no bias and no output projection,
    as the equations have none. Q, K and V come from one fused matmul.

    Without autograd (inference) it uses Q Kᵀ = I (W_Q W_Kᵀ) Iᵀ: one [d, 2d]
    product instead of [d, 3d], which matters because the IMU branch's
    750 x 2250 weights are read from memory on every call. The folded weight
    is cached and rebuilt whenever the parameter changes (its version counter:
    optimiser steps and load_state_dict bump it; a write through `.data` does
    not, so call `forget_folds(model)` after one).
    """

    dropout = 0.0  # training only (set_dropout); not in the config: inference is unchanged

    def __init__(self, width):
        super().__init__()
        self.width = width
        # Stored as [d, 3d] (in, out) so that x @ w needs no transpose: MKL runs the
        # 6 x 750 by 750 x 2250 IMU product ~1.5x faster this way than F.linear.
        bound = 1.0 / math.sqrt(width)  # nn.Linear's default init
        self.qkv = nn.Parameter(torch.empty(width, 3 * width).uniform_(-bound, bound))
        self._fold = (None, None)

    def forward(self, x):  # [B, T, d] -> [B, T, d]
        if torch.is_grad_enabled():
            q, k, v = torch.matmul(x, self.qkv).chunk(3, dim=-1)
        else:
            q, v = torch.matmul(x, self.folded()).chunk(2, dim=-1)
            k = x
        # SDPA's default scale is 1/sqrt(q.size(-1)) = 1/sqrt(d) (Eqs. 16-17); it
        # beat an explicit matmul-softmax-matmul ~2x at these sizes on CPU.
        return x + fn.dropout(fn.scaled_dot_product_attention(q, k, v), self.dropout, self.training)

    def last_tokens(self, x, t):
        """The outputs of the last ``t`` tokens only ([B, t, d]): their queries against every
        token's keys and values. The same values as ``forward(x)[:, -t:]`` (training path)."""
        d = self.width
        last = x[:, -t:]
        q, kv = column_matmuls(self.qkv, ((0, d), (d, 3 * d)), last, x)
        k, v = kv.chunk(2, dim=-1)
        return last + fn.dropout(fn.scaled_dot_product_attention(q, k, v), self.dropout, self.training)

    def last_columns(self, x, c):
        """The output's columns from ``c`` on only ([B, T, d - c]): every token's queries and keys,
        V's last columns. The same values as ``forward(x)[..., c:]`` (training path)."""
        d = self.width
        qk, v = column_matmuls(self.qkv, ((0, 2 * d), (2 * d + c, 3 * d)), x, x)
        q, k = qk.chunk(2, dim=-1)
        return x[..., c:] + fn.dropout(fn.scaled_dot_product_attention(q, k, v), self.dropout, self.training)

    def folded(self):
        """[W_Q W_Kᵀ | W_V], cached per parameter version."""
        w = self.qkv
        key = (-1 if w.is_inference() else w._version, w.data_ptr())  # inference tensors have no version
        if self._fold[0] != key:
            with torch.no_grad():
                wq, wk, wv = self.qkv.detach().chunk(3, dim=1)
                self._fold = (key, torch.cat((wq @ wk.T, wv), 1))
        return self._fold[1]

    def _apply(self, *args, **kwargs):  # .to(), .double(), ...: new storage, drop the fold
        self._fold = (None, None)
        return super()._apply(*args, **kwargs)

    def macs(self, tokens):
        return 3 * tokens * self.width ** 2 + 2 * tokens ** 2 * self.width


class _ColumnMatmuls(torch.autograd.Function):
    """``x_i @ w[:, lo_i:hi_i]`` for disjoint column ranges of one weight. Its backward writes every
    range's weight gradient straight into one buffer (and zeros the columns no range reads),
    where slicing the parameter would give each slice a zero-filled gradient of the whole weight
    to add up: at the IMU branch's 750 x 2250 that was 4 passes over 6.75 MB a step."""

    @staticmethod
    def forward(ctx, w, ranges, *xs):
        ctx.ranges = ranges
        ctx.save_for_backward(w, *xs)
        return tuple(torch.matmul(x, w[:, lo:hi]) for x, (lo, hi) in zip(xs, ranges, strict=True))

    @staticmethod
    def backward(ctx, *grads):
        w, *xs = ctx.saved_tensors
        gw = None
        if ctx.needs_input_grad[0]:
            gw = torch.empty_like(w)
            edges = 0
            for x, g, (lo, hi) in sorted(zip(xs, grads, ctx.ranges, strict=True), key=lambda t: t[2]):
                gw[:, edges:lo].zero_()
                torch.mm(x.reshape(-1, x.shape[-1]).T, g.reshape(-1, g.shape[-1]), out=gw[:, lo:hi])
                edges = hi
            gw[:, edges:].zero_()
        gxs = [g @ w[:, lo:hi].T if ctx.needs_input_grad[2 + k] else None
               for k, (g, (lo, hi)) in enumerate(zip(grads, ctx.ranges, strict=True))]
        return (gw, None, *gxs)


def column_matmuls(w, ranges, *xs):
    """(x_0 @ w[:, r_0], x_1 @ w[:, r_1], ...) for disjoint, increasing column ranges r_i = (lo, hi)."""
    if any(hi <= lo for lo, hi in ranges) or any(a[1] > b[0] for a, b in zip(ranges[:-1], ranges[1:], strict=True)):
        raise ValueError(f"column ranges must be non-empty, disjoint and increasing: {ranges}")
    return _ColumnMatmuls.apply(w, tuple(ranges), *xs)


def forget_folds(model):
    """Drop cached inference weights (needed only after writes through `.data`)."""
    for m in model.modules():
        if isinstance(m, SelfAttention):
            m._fold = (None, None)


def set_dropout(model, p):
    """Dropout p on every attention and feed-forward output before its residual add (training
    only: eval() and the folded live network ignore it)."""
    for m in model.modules():
        if isinstance(m, (SelfAttention, FeedForward)):
            m.dropout = p


class FeedForward(nn.Module):
    """Post-norm transformer tail of a block: LN(h + FFN(h)), per frame.

    ReLU as in Vaswani et al.: GELU alone cost 5-10x more per call on this CPU.
    """

    dropout = 0.0  # training only (set_dropout)

    def __init__(self, width, mult):
        super().__init__()
        self.up = nn.Linear(width, mult * width)
        self.down = nn.Linear(mult * width, width)
        self.norm = nn.LayerNorm(width)

    def forward(self, h):  # [B, S, d]
        return self.norm(h + fn.dropout(self.down(fn.relu(self.up(h))), self.dropout, self.training))

    def macs(self, tokens):
        return 2 * tokens * self.up.in_features * self.up.out_features


class DualAttentionBlock(nn.Module):
    """Paper Eqs. 4-24 plus Fig. 3's norms and feed-forward (post-norm).

    forward(x_seq, x_imu) takes the two inputs apart so that the first block can
    get the positional encoding on its sequential input only; later blocks pass
    one tensor (x_imu defaults to x_seq). Both are [B, S, N, F]; so is the output.
    """

    def __init__(self, frames, sensors, features, ffn=2):
        super().__init__()
        self.shape = (frames, sensors, features)
        self.seq = SelfAttention(sensors * features)   # tokens: frames, d_seq = N·F
        self.imu = SelfAttention(frames * features)    # tokens: IMUs, d_imu = S·F
        self.norm = nn.LayerNorm(sensors * features)   # over each frame's N·F values
        self.ffn = FeedForward(sensors * features, ffn)

    def forward(self, x_seq, x_imu=None, tail=None):
        """tail: only the last ``tail`` frames of the output (what the heads read after the last
        block): everything after the attention is per frame, so those frames' sequential queries,
        the IMU branch's V columns of those frames, the norms and the feed-forward are all they
        need; keys and attention weights still see the whole window (fastnet.py does the same
        for inference). The same values as ``forward(...)[:, -tail:]``."""
        x_imu = x_seq if x_imu is None else x_imu
        b, s, n, f = x_seq.shape
        if tail is not None and tail < s:
            a = self.seq.last_tokens(x_seq.reshape(b, s, n * f), tail)
            i = self.imu.last_columns(x_imu.transpose(1, 2).reshape(b, n, s * f), (s - tail) * f)
            s = tail
        else:
            a = self.seq(x_seq.reshape(b, s, n * f))                      # Eqs. 4, 6-8, 14, 16, 18, 20
            i = self.imu(x_imu.transpose(1, 2).reshape(b, n, s * f))       # Eqs. 5, 9-11, 15, 17, 19, 21
        # Eqs. 22-24: both to S x N x F and summed (the add reads the transposed view, no copy).
        h = a.reshape(b, s, n, f) + i.reshape(b, n, s, f).transpose(1, 2)
        h = self.norm(h.reshape(b, s, n * f))                         # Fig. 3's first LN
        return self.ffn(h).view(b, s, n, f)

    def macs(self):
        s, n, _ = self.shape
        return self.seq.macs(s) + self.imu.macs(n) + self.ffn.macs(s)


class SequentialAttentionBlock(nn.Module):
    """The "sequential attention only" baseline: the block without its IMU branch."""

    def __init__(self, frames, sensors, features, ffn=2):
        super().__init__()
        self.shape = (frames, sensors, features)
        self.seq = SelfAttention(sensors * features)
        self.norm = nn.LayerNorm(sensors * features)
        self.ffn = FeedForward(sensors * features, ffn)

    def forward(self, x_seq, x_imu=None, tail=None):  # x_imu: unused, for a common signature; tail: as the dual block's
        b, s, n, f = x_seq.shape
        if tail is not None and tail < s:
            h, s = self.norm(self.seq.last_tokens(x_seq.reshape(b, s, n * f), tail)), tail
        else:
            h = self.norm(self.seq(x_seq.reshape(b, s, n * f)))
        return self.ffn(h).view(b, s, n, f)

    def macs(self):
        s = self.shape[0]
        return self.seq.macs(s) + self.ffn.macs(s)


def future_basis(future, basis):
    """[1 + future, 1 + K] map from (current pose, K coefficients) to frames.

    Row 0 is the current frame; row t adds the offset sum_k B[t, k] c_k to it.
    B holds the first K orthonormal DCT-II vectors over the future frames
    (smooth trajectories, as in Mao et al. 2019); K = 0 or K >= future means
    one free offset per frame (B = identity).
    """
    if basis <= 0 or basis >= future:
        dct = torch.eye(future)
    else:
        t = torch.arange(future, dtype=torch.float32)[:, None] + 0.5
        k = torch.arange(basis, dtype=torch.float32)[None]
        dct = torch.cos(math.pi * t * k / future) * math.sqrt(2.0 / future)
        dct[:, 0] = 1.0 / math.sqrt(future)
    m = torch.zeros(1 + future, 1 + dct.shape[1])
    m[:, 0] = 1.0
    m[1:, 1:] = dct
    return m


class PoseHead(nn.Module):
    """Small fully connected head shared by every net.

    Reads the last `tail` frames' features (attention has already mixed the whole
    window into each of them), one hidden ReLU layer, then the current frame's
    6D pose and K coefficients of the future frames' offsets from it (see
    `future_basis`). Starts near identity rotations.
    """

    def __init__(self, width, joints, future, hidden, tail, basis):
        super().__init__()
        self.joints, self.tail = joints, tail
        m = future_basis(future, basis)
        self.register_buffer("expand", m, persistent=False)  # a function of the config
        self.fc1 = nn.Linear(tail * width, hidden)
        self.fc2 = nn.Linear(hidden, m.shape[1] * joints * 6)
        with torch.no_grad():
            self.fc2.weight.mul_(0.01)  # small, not zero: gradients reach fc1 from step one
            self.fc2.bias.zero_()
            self.fc2.bias[: joints * 6] = torch.tensor(IDENTITY_6D).repeat(joints)

    def forward(self, h):  # [B, S, D] -> [B, 1 + future, J, 6]
        c = self.fc2(fn.relu(self.fc1(h[:, -self.tail:].flatten(1))))
        y = torch.matmul(self.expand, c.view(h.shape[0], self.expand.shape[1], -1))
        return y.view(h.shape[0], self.expand.shape[0], self.joints, 6)

    def macs(self):
        rows, cols = self.expand.shape
        return (self.fc1.in_features * self.fc1.out_features + self.fc2.in_features * self.fc2.out_features
                + rows * cols * self.joints * 6)


class RootHead(nn.Module):
    """Root-motion head (issue 12): per frame 0..future, two contact logits (left, right foot)
    and the root velocity (m/s, that frame's heading frame). One hidden ReLU layer on the same
    last `tail` frames' features as the pose head; one free output per frame (contacts switch
    too fast for the pose head's smooth DCT basis). Starts at logits 0 and velocity 0."""

    OUT = 5

    def __init__(self, width, future, hidden, tail):
        super().__init__()
        self.tail, self.frames = tail, 1 + future
        self.fc1 = nn.Linear(tail * width, hidden)
        self.fc2 = nn.Linear(hidden, self.frames * self.OUT)
        with torch.no_grad():
            self.fc2.weight.mul_(0.01)
            self.fc2.bias.zero_()

    def forward(self, h):  # [B, S, D] -> [B, 1 + future, 5]
        return self.fc2(fn.relu(self.fc1(h[:, -self.tail:].flatten(1)))).view(h.shape[0], self.frames, self.OUT)

    def macs(self):
        return self.fc1.in_features * self.fc1.out_features + self.fc2.in_features * self.fc2.out_features


class RootBranch(nn.Module):
    """Root-motion branch (config root="imu"): the same outputs as RootHead, from the normalised
    IMU window itself, beside the attention trunk rather than on its features. A per-frame
    embedding, three strided temporal convolutions (50 -> 25 -> 13 -> 7 frames: cadence and
    stride live in the window's time axis) and two dense layers. The trunk's last frames
    carry the pose, not the body's speed: on the validation walks the trunk head regressed
    about half the true speed; this branch, trained on the same windows, most of it
    (docs/benchmarks.md, root translation)."""

    OUT, WIDTH, STRIDES = 5, 128, 3

    def __init__(self, width, frames, future, hidden):
        super().__init__()
        self.frames = 1 + future
        self.embed = nn.Linear(width, self.WIDTH)
        self.conv = nn.ModuleList(nn.Conv1d(self.WIDTH, self.WIDTH, 5, 2, 2) for _ in range(self.STRIDES))
        self.steps = [frames]
        for _ in range(self.STRIDES):
            self.steps.append((self.steps[-1] + 1) // 2)
        self.fc1 = nn.Linear(self.WIDTH * self.steps[-1], hidden)
        self.fc2 = nn.Linear(hidden, self.frames * self.OUT)
        with torch.no_grad():
            self.fc2.weight.mul_(0.01)
            self.fc2.bias.zero_()

    def forward(self, z):  # [B, S, N, F] normalised window -> [B, 1 + future, 5]
        h = fn.gelu(self.embed(z.flatten(2))).transpose(1, 2)
        for conv in self.conv:
            h = fn.gelu(conv(h))
        return self.fc2(fn.gelu(self.fc1(h.flatten(1)))).view(z.shape[0], self.frames, self.OUT)

    def macs(self):
        convs = sum(self.WIDTH * self.WIDTH * 5 * n for n in self.steps[1:])
        return (self.steps[0] * self.embed.in_features * self.WIDTH + convs
                + self.fc1.in_features * self.fc1.out_features + self.fc2.in_features * self.fc2.out_features)


def root_module(root, width, trunk_width, frames, future, hidden, tail):
    """The root-motion module a config's ``root`` names: None (pose only), True (RootHead on
    the trunk's features: checkpoints made before the branch) or "imu" (RootBranch)."""
    if not root:
        return None
    if root == "imu":
        return RootBranch(width, frames, future, hidden)
    return RootHead(trunk_width, future, hidden, min(tail, frames))


class _Heads(nn.Module):
    """The pose head and the root heads on a subclass's ``trunk``: one trunk pass for both."""

    def forward(self, x):  # [B, S, N, F]
        return self.head(self.trunk(x))

    def forward_root(self, x):
        """(pose [B, 1 + future, J, 6], root [B, 1 + future, 5]) from one trunk pass."""
        h = self.trunk(x)
        return self.head(h), self.root_head(x if self.root_from_input else h)

    def heads_tail(self):
        """With autograd on (training), the frames of the trunk's output the heads read; None:
        all of them. Without it (eval, bake, live) the trunk computes every frame, as it always did."""
        return self.head.tail if torch.is_grad_enabled() else None


class PoseNet(_Heads):
    """Positional encoding, `layers` stacked attention blocks, fully connected head
    (and, with a config ``root``, the root-motion module beside it: ``forward_root``)."""

    def __init__(self, arch="dual", layers=3, sensors=6, frames=WINDOW, features=FEATURES, joints=len(JOINTS),
                 future=FUTURE, hidden=256, ffn=2, tail=4, basis=10, root=False, root_hidden=None):
        super().__init__()
        block = {"dual": DualAttentionBlock, "seq": SequentialAttentionBlock}[arch]
        self.sensors, self.frames, self.features = sensors, frames, features
        self.pe = PositionalEncoding(frames, sensors, features)
        self.blocks = nn.ModuleList(block(frames, sensors, features, ffn) for _ in range(layers))
        self.head = PoseHead(sensors * features, joints, future, hidden, min(tail, frames), basis)
        self.root_head = root_module(root, sensors * features, sensors * features, frames, future,
                                     root_hidden or hidden, tail)
        self.root_from_input = root == "imu"

    def trunk(self, x):  # [B, S, N, F] -> [B, S, N·F] ([B, tail, N·F] in training: heads_tail)
        tail, last = self.heads_tail(), len(self.blocks) - 1
        h = self.blocks[0](self.pe(x), x, tail=tail if last == 0 else None)  # PE on the sequential input only (§4.4)
        for k, blk in enumerate(self.blocks[1:], 1):
            h = blk(h, tail=tail if k == last else None)
        return h.flatten(2)

    def macs(self):
        return sum(b.macs() for b in self.blocks) + self.head.macs() + (
            self.root_head.macs() if self.root_head is not None else 0)


class BiRNN(_Heads):
    """DIP-style baseline [HKA*18]: input dense layer, 2-layer bidirectional LSTM
    with `rnn` units per direction, then the same head as PoseNet.

    It sees the same past-only window as the attention nets (DIP also looked a
    few frames ahead; here every model is causal so they compare fairly).
    """

    def __init__(self, sensors=6, frames=WINDOW, features=FEATURES, joints=len(JOINTS), future=FUTURE, hidden=256,
                 tail=4, basis=10, rnn=512, root=False, root_hidden=None):
        super().__init__()
        self.sensors, self.frames, self.features = sensors, frames, features
        self.embed = nn.Linear(sensors * features, rnn)
        self.lstm = nn.LSTM(rnn, rnn, num_layers=2, bidirectional=True, batch_first=True)
        self.head = PoseHead(2 * rnn, joints, future, hidden, min(tail, frames), basis)
        self.root_head = root_module(root, sensors * features, 2 * rnn, frames, future, root_hidden or hidden, tail)
        self.root_from_input = root == "imu"

    def trunk(self, x):
        return self.lstm(fn.relu(self.embed(x.flatten(2))))[0]

    def macs(self):
        r, s = self.lstm.hidden_size, self.frames
        lstm = s * 2 * 4 * r * ((r + r) + (2 * r + r))  # 2 layers x 2 directions x 4 gates
        return s * self.embed.in_features * r + lstm + self.head.macs()


def count_flops(model, sensors=None):
    """Analytic cost of one forward at batch 1: matmul MACs (FLOPs = 2·MACs).

    Norms, softmax and activations are left out (under 1% here).
    """
    if sensors is not None and sensors != model.sensors:
        raise ValueError(f"model was built for {model.sensors} sensors, not {sensors}")
    macs = model.macs()
    params = sum(p.numel() for p in model.parameters())
    return {"macs": macs, "flops": 2 * macs, "params": params}
