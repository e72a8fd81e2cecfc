"""The dual-attention network against the paper's equations, and its helpers."""
import math

import pytest
import torch
from dualpose.model.network.networks import (
    IDENTITY_6D,
    DualAttentionBlock,
    PoseNet,
    build_model,
    count_flops,
    model_config,
)
from dualpose.model.network.streaming import StreamingPredictor
from dualpose.model.network.timing import benchmark_inference


def _randomise_norms(block):
    with torch.no_grad():
        for m in block.modules():
            if isinstance(m, torch.nn.LayerNorm):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.5, 0.5)


def _reference_block(block, x_seq, x_imu):
    """Eqs. 4-24 written out with explicit matmuls, then LN, FFN + residual, LN."""
    b, s, n, f = x_seq.shape
    i_seq = x_seq.reshape(b, s, n * f)                          # Eq. 4
    i_imu = x_imu.permute(0, 2, 1, 3).reshape(b, n, s * f)      # Eq. 5
    wq_s, wk_s, wv_s = block.seq.qkv.chunk(3, dim=1)
    wq_i, wk_i, wv_i = block.imu.qkv.chunk(3, dim=1)
    q_s, k_s, v_s = i_seq @ wq_s, i_seq @ wk_s, i_seq @ wv_s    # Eqs. 6-8
    q_i, k_i, v_i = i_imu @ wq_i, i_imu @ wk_i, i_imu @ wv_i    # Eqs. 9-11
    d_seq, d_imu = n * f, s * f                                 # Eqs. 12-13
    score_s = q_s @ k_s.transpose(1, 2)                         # Eq. 14
    score_i = q_i @ k_i.transpose(1, 2)                         # Eq. 15
    ar_s = torch.softmax(score_s / math.sqrt(d_seq), dim=-1)    # Eq. 16
    ar_i = torch.softmax(score_i / math.sqrt(d_imu), dim=-1)    # Eq. 17
    out_s = ar_s @ v_s + i_seq                                  # Eqs. 18, 20
    out_i = ar_i @ v_i + i_imu                                  # Eqs. 19, 21
    out_s2 = out_s.reshape(b, s, n, f)                          # Eq. 22
    out_i2 = out_i.reshape(b, n, s, f).permute(0, 2, 1, 3)      # Eq. 23
    att = (out_s2 + out_i2).reshape(b, s, n * f)                # Eq. 24

    def ln(h, norm):
        mu = h.mean(-1, keepdim=True)
        var = h.var(-1, unbiased=False, keepdim=True)
        return (h - mu) / torch.sqrt(var + norm.eps) * norm.weight + norm.bias

    h = ln(att, block.norm)
    ffn = block.ffn
    z = torch.relu(h @ ffn.up.weight.T + ffn.up.bias) @ ffn.down.weight.T + ffn.down.bias
    return ln(h + z, ffn.norm).reshape(b, s, n, f)


@pytest.mark.parametrize("grad", [True, False], ids=["training-path", "inference-path"])
def test_dual_block_matches_equations(grad):
    torch.manual_seed(0)
    s, n, f = 5, 3, 4
    block = DualAttentionBlock(s, n, f).double()
    _randomise_norms(block)
    x_seq = torch.randn(2, s, n, f, dtype=torch.float64)
    x_imu = torch.randn(2, s, n, f, dtype=torch.float64)
    with torch.no_grad():
        want = _reference_block(block, x_seq, x_imu)
    with torch.set_grad_enabled(grad):
        got = block(x_seq, x_imu)
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10)
    # Later blocks: one tensor feeds both branches.
    with torch.set_grad_enabled(grad):
        torch.testing.assert_close(block(x_seq), block(x_seq, x_seq), rtol=0, atol=0)


def test_inference_fold_follows_weight_updates():
    torch.manual_seed(1)
    net = build_model(model_config(layers=2, frames=8, future=4, hidden=32))
    x = torch.randn(3, 8, 6, 15)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(2):
        with torch.no_grad():
            folded = net(x)
        torch.testing.assert_close(folded, net(x).detach(), rtol=1e-5, atol=1e-5)
        net(x).square().mean().backward()
        opt.step()
        opt.zero_grad()
    net.load_state_dict(build_model(model_config(layers=2, frames=8, future=4, hidden=32)).state_dict())
    with torch.inference_mode():
        folded = net(x)
    torch.testing.assert_close(folded, net(x).detach(), rtol=1e-5, atol=1e-5)


def test_positional_encoding_reaches_only_the_sequential_branch():
    torch.manual_seed(2)
    net = PoseNet("dual", layers=2, sensors=3, frames=5, features=4, future=2, hidden=16)
    seen = {}
    first = net.blocks[0]
    first.seq.register_forward_hook(lambda m, i, o: seen.__setitem__("seq_in", i[0].clone()))
    first.imu.register_forward_hook(lambda m, i, o: seen.__setitem__("imu_in", i[0].clone()))
    x = torch.randn(2, 5, 3, 4)
    with torch.no_grad():
        out0 = net(x)
        seq0, imu0 = seen["seq_in"], seen["imu_in"]
        net.pe.pe.add_(torch.randn_like(net.pe.pe))
        out1 = net(x)
    assert not torch.allclose(seen["seq_in"], seq0)      # PE feeds the sequential branch
    assert torch.equal(seen["imu_in"], imu0)             # and never the IMU branch
    assert torch.equal(imu0, x.transpose(1, 2).reshape(2, 3, 20))
    assert not torch.allclose(out0, out1)
    # With the sequential branch switched off, the PE has no effect at all.
    first.seq = _Zero()
    with torch.no_grad():
        before = net(x)
        net.pe.pe.add_(torch.randn_like(net.pe.pe))
        assert torch.equal(net(x), before)


class _Zero(torch.nn.Module):
    def forward(self, x):
        return torch.zeros_like(x)


@pytest.mark.parametrize("sensors", [6, 8, 10, 12])
def test_output_shapes(sensors):
    torch.manual_seed(3)
    x = torch.randn(2, 50, sensors, 15)
    cases = [("dual", 1), ("dual", 3), ("dual", 6), ("seq", 1), ("seq", 3), ("seq", 6), ("birnn", 2)]
    with torch.inference_mode():
        for arch, layers in cases:
            net = build_model(model_config(arch=arch, layers=layers, sensors=sensors))
            assert net(x).shape == (2, 31, 22, 6), (arch, layers)


def test_identity_at_initialisation():
    torch.manual_seed(4)
    identity = torch.tensor(IDENTITY_6D)
    for arch in ("dual", "seq", "birnn"):
        net = build_model(model_config(arch=arch, layers=1, frames=20))
        with torch.no_grad():
            out = net(torch.randn(3, 20, 6, 15))
        assert (out - identity).abs().max() < 0.05, arch


def test_streaming_equals_offline():
    torch.manual_seed(5)
    net = build_model(model_config(layers=3, frames=12, future=6))
    take = torch.randn(30, 6, 15)
    live = StreamingPredictor(net, frames=12)
    for _ in range(2):
        outs = [live.push(frame) for frame in take]
        assert all(o is None for o in outs[:11])
        with torch.inference_mode():
            windows = take.unfold(0, 12, 1).permute(0, 3, 1, 2)  # [19, 12, 6, 15]
            batched = net(windows)
            for t in range(11, 30):
                single = net(take[t - 11:t + 1].unsqueeze(0))[0]
                assert torch.equal(outs[t], single)              # exactly the offline call
                torch.testing.assert_close(outs[t], batched[t - 11], rtol=0, atol=1e-5)
        live.reset()
    with pytest.raises(ValueError):
        live.push(torch.zeros(5, 15))


def test_dropout_trains_only():
    from dualpose.model.network.networks import set_dropout
    torch.manual_seed(7)
    net = build_model(model_config(layers=2, frames=10, future=4))
    x = torch.randn(2, 10, 6, 15)
    with torch.no_grad():
        plain = net(x)
        set_dropout(net, 0.3)
        assert torch.equal(net.eval()(x), plain)          # inference: unchanged
        noisy = net.train()(x)
    assert not torch.allclose(noisy, plain, atol=1e-4)     # training: outputs dropped
    assert {m.dropout for m in net.modules() if hasattr(m, "dropout")} == {0.3}


@pytest.mark.slow   # 3-6 s: the fast tier stays under 3 minutes
def test_small_net_learns():
    torch.manual_seed(6)
    net = build_model(model_config(layers=1, frames=10, future=4, hidden=64))
    x = torch.randn(8, 10, 6, 15)
    y = torch.randn(8, 5, 22, 6) * 0.3 + torch.tensor(IDENTITY_6D)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(300):
        loss = (net(x) - y).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0], (losses[0], losses[-1])


def _by_hand(arch, layers):
    """(params, FLOPs) of model_config(arch, layers) at the defaults, from the paper's shapes: S = 50
    frames, N = 6 IMUs, F = 15 features, d = N·F = 90 (the IMU branch's width S·F = 750), FFN x2, the
    head on the last 4 frames (hidden 256) to 1 + 10 basis rows x 22 joints x 6."""
    s, n, f = 50, 6, 15
    d, d_imu, out = n * f, s * f, (1 + 10) * 22 * 6
    block = 3 * d * d + 2 * d + (d * 2 * d + 2 * d) + (2 * d * d + d) + 2 * d   # QKV, LN, up, down, LN
    block_macs = 3 * s * d * d + 2 * s * s * d + 2 * s * d * 2 * d   # QKV, QKᵀ and AV, FFN
    if arch == "dual":   # the IMU branch: its QKV, its QKᵀ and AV over 6 tokens
        block += 3 * d_imu * d_imu
        block_macs += 3 * n * d_imu * d_imu + 2 * n * n * d_imu
    head = (4 * d * 256 + 256) + (256 * out + out)
    head_macs = 4 * d * 256 + 256 * out + 31 * 11 * 22 * 6           # fc1, fc2, the basis expansion
    return layers * block + head, 2 * (layers * block_macs + head_macs)


def test_config_and_costs():
    config = model_config(arch="seq", layers=6)
    assert all(v is None or isinstance(v, (int, float, str)) for v in config.values())   # primitives: a checkpoint
    net = build_model(config)
    assert len(net.blocks) == 6
    cost = count_flops(net, 6)
    assert (cost["params"], cost["flops"]) == _by_hand("seq", 6) and cost["params"] == 809560
    assert cost["flops"] == 2 * cost["macs"]
    dual = count_flops(build_model(model_config(arch="dual", layers=3)), 6)
    assert (dual["params"], dual["flops"]) == _by_hand("dual", 3)
    with pytest.raises(ValueError):
        model_config(arch="lstm")
    with pytest.raises(ValueError):
        model_config(width=3)
    with pytest.raises(ValueError):
        count_flops(net, 8)


class _Scripted:
    """A model whose forwards take scripted times on the bench's clock (``perf_counter``): the
    bench's figures can then be checked against the samples themselves."""

    frames, features = 10, 15

    def __init__(self, ms):
        self.ms, self.calls, self.now, self.training = list(ms), 0, 0.0, True

    def perf_counter(self):
        return self.now

    def eval(self):
        self.training = False
        return self

    def train(self, mode=True):
        self.training = mode
        return self

    def __call__(self, x):
        # What the bench promises: one random window at batch 1, inference mode, its threads.
        assert x.shape == (1, 10, 6, 15) and not self.training and torch.is_inference_mode_enabled()
        assert torch.get_num_threads() == 1
        self.now += self.ms[self.calls] / 1e3
        self.calls += 1


def test_benchmark_reports_times(monkeypatch):
    import types

    from dualpose.model.network import timing as bench
    g = torch.Generator().manual_seed(0)
    timed = (0.5 + 4.5 * torch.rand(200, generator=g, dtype=torch.float64)).tolist()
    model = _Scripted([1000.0] * 30 + timed)   # the warm-up takes a second a call: it must not count
    monkeypatch.setattr(bench, "time", types.SimpleNamespace(perf_counter=model.perf_counter))
    threads = torch.get_num_threads()
    result = benchmark_inference(model, 6, threads=1)   # the defaults: 200 runs after 30 warm-up
    assert set(result) == {"median_ms", "p90_ms", "threads"} and result["threads"] == 1
    assert model.calls == 230 and model.training and torch.get_num_threads() == threads   # restored
    t = torch.tensor(timed, dtype=torch.float64)
    # The median of the 200 timed forwards; the 90th percentile by nearest rank (the higher sample).
    assert result["median_ms"] == pytest.approx(float(torch.quantile(t, 0.5)), rel=1e-9)
    assert result["p90_ms"] == pytest.approx(float(torch.quantile(t, 0.9, interpolation="higher")), rel=1e-9)


@pytest.mark.slow   # 6-15 s: the fast tier stays under 3 minutes
def test_bench_infer_smoke(capsys, monkeypatch):
    """Every row of `bench infer` runs its network through the bench, and its figures follow from
    its cost and its time: the clocks are explicit (each timed forward 2 ms on the bench's clock,
    the 10 peak matmuls 0.1 s on the peak's), the costs counted by hand from the layer shapes."""
    import types

    import bpy  # noqa: F401  (the CLI package loads Blender modules)
    from dualpose.addon.bench import infer
    from dualpose.addon.bench.infer import bench_infer
    from dualpose.addon.cli.bench import _print
    from dualpose.model.network import timing as bench

    def stepping(step, calls):
        clock = [0.0]

        def perf_counter():   # every reading `step` s after the one before
            calls.append(step)
            clock[0] += step
            return clock[0]
        return types.SimpleNamespace(perf_counter=perf_counter)
    timed, peaks = [], []
    monkeypatch.setattr(bench, "time", stepping(0.002, timed))
    monkeypatch.setattr(infer, "time", stepping(0.1, peaks))
    out = bench_infer(2)
    _print({"infer": out})   # the CLI's own printer, as `dualpose bench infer` runs it
    assert "matmul_peak_before_after: [" in capsys.readouterr().out
    rows = {(m["arch"], m["layers"], m["variant"]): m for m in out["models"]}
    want = {("birnn", 2, "plain")} | {(a, n, "plain") for a, n in (("seq", 1), ("seq", 3), ("seq", 6), ("dual", 1),
                                                                  ("dual", 3), ("dual", 6))}
    want |= {("dual", n, v) for n in (1, 3) for v in ("fast-fp32", "fast-int8", "live-tick")}
    want |= {("dual", 1, "bundled-fast-fp32"), ("dual", 1, "bundled-live-tick")}   # the shipped network, its tick
    assert set(rows) == want and len(out["models"]) == len(want) and out["threads"] == 2
    # Each row timed 2 runs (two clock readings each), the peak once before and once after.
    assert len(timed) == 2 * 2 * len(want) and len(peaks) == 2 * 2
    peak = 2 * 1024 ** 3 * 10 / 0.1 / 1e9   # 10 matmuls of 1024x1024 in 0.1 s, GFLOP/s
    assert out["matmul_peak_before_after"] == [round(peak, 1)] * 2 and out["matmul_peak_gflops"] == round(peak, 1)
    for key, m in rows.items():
        assert m["median_ms"] == m["p90_ms"] == 2.0, m
        if key[0] in ("seq", "dual") and "bundled" not in key[2]:
            # A fold, int8 or the live tick keeps its network's nominal cost: the plain one's, by hand.
            params, flops = _by_hand(key[0], key[1])
            assert (m["params"], m["mflops"]) == (params, round(flops / 1e6, 1)), m
            # FLOPs per second, in GFLOP/s (the bench rounds its rate to 0.1 before the share)
            assert m["gflops_per_s"] == pytest.approx(flops / 0.002 / 1e9, abs=0.051), m
            assert m["peak_pct"] == pytest.approx(100 * flops / 0.002 / 1e9 / peak, abs=0.06), m
