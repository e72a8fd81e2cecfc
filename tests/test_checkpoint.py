"""Checkpoints round-trip with weights_only=True; damaged or mismatched ones are refused."""
import pickle

import pytest
import torch
from dualpose.model.base import skeleton
from dualpose.model.base.errors import DualPoseError
from dualpose.model.network import checkpoint, networks
from dualpose.model.network.posemodel import PoseModel
from dualpose.model.network.streaming import StreamingPredictor


def make(sensors=6, arch="dual", layers=1):
    torch.manual_seed(0)
    cfg = networks.model_config(arch=arch, layers=layers, sensors=sensors)
    return PoseModel(cfg, skeleton.layout(sensors), torch.randn(sensors, 15) * 0.1, torch.rand(sensors, 15) + 0.5)


def window(n=6, b=2):
    torch.manual_seed(1)
    rot = torch.linalg.qr(torch.randn(b, 50, n, 3, 3))[0]
    return torch.cat((rot.reshape(b, 50, n, 9), torch.randn(b, 50, n, 6)), -1)


def test_round_trip_same_output(tmp_path):
    model = make().eval()
    path = checkpoint.save(tmp_path / "m.pt", model, {"note": "test"})
    loaded, ckpt = checkpoint.load(path)
    x = window()
    with torch.no_grad():
        assert torch.allclose(model(x), loaded(x), atol=1e-6)
    assert ckpt["meta"]["note"] == "test" and ckpt["sites"] == list(skeleton.layout(6))
    raw = torch.load(path, weights_only=True)
    assert set(raw) >= {"config", "skeleton", "sites", "state_dict", "format_version"}


def test_output_steps_are_recorded_and_older_files_read_as_off(tmp_path):
    model = make().eval()
    path = checkpoint.save(tmp_path / "m.pt", model)
    assert checkpoint.load(path)[0].anchor == 0.0
    checkpoint.set_output(path, "decay", 0.3, 6.0)
    loaded = checkpoint.load(path)[0]
    steps = (loaded.sensed, loaded.smooth, loaded.anchor, loaded.knee_hinge, loaded.spread)
    assert steps == ("decay", 0.3, 6.0, True, True)
    # The anchor changes the forecast, never the current frame: the same steps with the anchor
    # off are the reference.
    checkpoint.set_output(path, "decay", 0.3, 0.0)
    unanchored = checkpoint.load(path)[0]
    assert unanchored.anchor == 0.0
    checkpoint.set_output(path, "decay", 0.3, 6.0)
    with torch.no_grad():
        x = window()
        out, ref = loaded(x), unanchored(x)
    assert torch.equal(out[:, 0], ref[:, 0])
    assert (out[:, 1:] - ref[:, 1:]).abs().amax() > 1e-3
    raw = torch.load(path, weights_only=True)
    del raw["output"]["anchor"], raw["output"]["knee_hinge"], raw["output"]["spread"]   # from before all three
    torch.save(raw, path)
    old = checkpoint.load(path)[0]
    assert old.anchor == 0.0 and not old.knee_hinge and not old.spread
    with pytest.raises(DualPoseError, match="anchor"):
        checkpoint.set_output(path, "decay", 0.3, -1.0)


def test_truncated_file_refused(tmp_path):
    path = checkpoint.save(tmp_path / "m.pt", make())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DualPoseError, match="truncated"):
        checkpoint.load(path)


def test_pickled_code_refused(tmp_path):
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"kind": checkpoint.KIND, "x": print}, f)
    with pytest.raises(DualPoseError, match="not a loadable"):
        checkpoint.load(path)


def test_tampered_weights_refused(tmp_path):
    path = checkpoint.save(tmp_path / "m.pt", make())
    raw = torch.load(path, weights_only=True)
    key = next(iter(raw["state_dict"]))
    raw["state_dict"][key] = torch.zeros(3)
    torch.save(raw, path)
    with pytest.raises(DualPoseError, match="do not fit"):
        checkpoint.load(path)


def test_mismatches_refused(tmp_path):
    path = checkpoint.save(tmp_path / "m.pt", make())
    with pytest.raises(DualPoseError, match="bindings"):
        checkpoint.load(path, sites=skeleton.layout(8))
    raw = torch.load(path, weights_only=True)
    for change, msg in ((("format_version", 99), "format"), (("skeleton", {"joints": ["a"]}), "skeleton")):
        bad = dict(raw)
        bad[change[0]] = change[1]
        torch.save(bad, tmp_path / "bad.pt")
        with pytest.raises(DualPoseError, match=msg):
            checkpoint.load(tmp_path / "bad.pt")


def test_streaming_equals_offline_through_the_wrapper():
    model = make().eval()
    x = window(b=1)
    stream = StreamingPredictor(model)
    outs = [stream.push(x[0, t]) for t in range(50)]
    assert all(o is None for o in outs[:-1])
    with torch.no_grad():
        assert torch.allclose(outs[-1], model(x)[0], atol=1e-6)


def test_heading_normalisation_makes_output_yaw_equivariant():
    model = make().eval()
    x = window(b=1)
    yaw = torch.tensor(0.7)
    h = torch.tensor([[yaw.cos(), -yaw.sin(), 0], [yaw.sin(), yaw.cos(), 0], [0, 0, 1.0]])
    rot = h @ x[..., :9].reshape(1, 50, 6, 3, 3)
    acc = (h @ x[..., 9:12].unsqueeze(-1)).squeeze(-1)
    turned = torch.cat((rot.reshape(1, 50, 6, 9), acc, x[..., 12:]), -1)
    from dualpose.model.base.rotations import matrix_from_sixd
    with torch.no_grad():
        a, b = matrix_from_sixd(model(x)), matrix_from_sixd(model(turned))
    assert torch.allclose(h @ a[:, :, 0], b[:, :, 0], atol=1e-4)     # root turns with the body
    assert torch.allclose(a[:, :, 1:], b[:, :, 1:], atol=1e-4)       # the pose does not change
