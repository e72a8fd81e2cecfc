"""The input accelerations' causal low-pass: its response by hand, causality, and the same values
live (sample by sample) as offline (over a clip)."""
import cmath
import math

import pytest
import torch
from dualpose.model.base import accfilter, skeleton
from dualpose.model.base.rotations import quat_to_matrix
from dualpose.model.network import networks
from dualpose.model.network.posemodel import PoseModel
from dualpose.model.network.streaming import FastStreamingPredictor, StreamingPredictor
from dualpose.model.training import data


def _gain(hz, f, fs=60.0):
    b0, b1, b2, a1, a2 = accfilter.coefficients(hz, fs)
    z = cmath.exp(-2j * math.pi * f / fs)
    return abs((b0 + b1 * z + b2 * z * z) / (1 + a1 * z + a2 * z * z))


def test_butterworth_response_by_hand():
    assert _gain(5.0, 0.0) == pytest.approx(1.0)                  # unity at DC
    assert _gain(5.0, 5.0) == pytest.approx(1 / math.sqrt(2))     # -3 dB at the cut-off
    assert _gain(5.0, 20.0) < 0.06                                # 2nd order: about -25 dB two octaves up
    with pytest.raises(ValueError, match="Nyquist"):
        accfilter.coefficients(30.0)


def test_causal_and_at_rest_on_the_first_value():
    x = torch.randn(200, 2, 3, generator=torch.Generator().manual_seed(0))
    y = accfilter.sequence(x, 4.0)
    x2 = x.clone()
    x2[120:] += 5.0                       # change the future only
    assert torch.equal(accfilter.sequence(x2, 4.0)[:120], y[:120])
    const = torch.full((50, 3), 2.5)
    assert torch.allclose(accfilter.sequence(const, 4.0), const, atol=1e-12)   # no start-up transient


def _clip(frames=130, sensors=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    imu = torch.randn(frames, sensors, 15, generator=g)
    q = torch.nn.functional.normalize(torch.randn(frames, sensors, 4, generator=g), dim=-1)
    imu[..., :9] = quat_to_matrix(q.double()).float().reshape(frames, sensors, 9)
    imu[..., 9:12] *= 3.0
    return imu


@pytest.mark.parametrize("predictor", [StreamingPredictor, FastStreamingPredictor])
def test_live_sees_what_offline_sees(predictor):
    torch.manual_seed(0)
    sites = list(skeleton.layout(6))
    model = PoseModel(networks.model_config(arch="dual", layers=1, sensors=6, acc_lowpass_hz=5.0), sites).eval()
    imu = _clip()
    clip = {"imu": imu, "sites": sites, "rotations": torch.eye(3).expand(imu.shape[0], 22, 3, 3).clone(),
            "root": torch.eye(4).expand(imu.shape[0], 4, 4).clone()}
    windows = data.Windows([clip], sites, stride=1, acc_lowpass=model.acc_lowpass)
    live = predictor(model) if predictor is StreamingPredictor else predictor(model, trace=False)
    outs = [live.push(frame) for frame in imu]
    worst = 0.0
    with torch.inference_mode():
        for k, (_, f) in enumerate(windows.index):
            x = windows.batch([k])[0]
            worst = max(worst, float((model(x)[0] - outs[f]).abs().max()))
    assert worst < 1e-4
    # and the filter matters: unfiltered windows give other poses
    raw = data.Windows([clip], sites, stride=1)
    with torch.inference_mode():
        assert float((model(raw.batch([0])[0])[0] - outs[windows.index[0][1]]).abs().max()) > 1e-3
