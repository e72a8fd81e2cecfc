"""The live tick's cheaper forms (issue 24): the same poses as eval's offline path, the live
output steps equal to PoseModel's, and `bench tick`'s figures consistent with themselves.

Independent of the bundled checkpoint's exact weights: every comparison is live against
offline on whatever checkpoint is there.
"""
import json
import queue

import pytest
import torch
from dualpose.model.base import skeleton
from dualpose.model.base.rotations import sixd_from_matrix
from dualpose.model.output import sensed

SITES = list(skeleton.layout(6))

pytestmark = pytest.mark.usefixtures("registered")


def _replayed_take():
    """The bundled synthetic take as its six sensors report it, frame by frame."""
    from dualpose.addon.bench.tick import _packets
    return _packets(SITES)


def test_live_path_equals_eval_offline_path_on_a_replayed_take():
    """The take's packets through the live session (worker round, ticks, frames, the traced
    network, the live output steps, the filter, the float root tracker and foot lock) give the
    poses and root path of eval's offline path on the frames the session built
    (translation.current_outputs, then footlock.fuse_and_lock, as rootmetrics runs them)."""
    from dualpose.addon.blender import live
    from dualpose.addon.core.protocols import Packet, RawSample
    from dualpose.addon.core.session import LiveSession
    from dualpose.addon.core.worker import InferenceWorker
    from dualpose.model.root import footlock, translation
    predictor, _, _ = live.predictor_for(SITES)
    assert predictor.traced and predictor.steps is not None
    frames = []
    append = predictor.append
    predictor.append = lambda frame: (frames.append(frame.clone()), append(frame))[1]
    s = LiveSession(predictor, SITES)
    w = InferenceWorker(s, queue.Queue())
    shown, roots = [], []
    for k, reading in enumerate(_replayed_take()[:160]):
        pose = w.process([Packet(i, RawSample(*r), k / 60) for i, r in enumerate(reading)], now=k / 60 + 1e-3)
        w.take()
        if pose is not None:
            shown.append(pose.local)
            roots.append(pose.root)
    model = predictor.model
    x = torch.stack(frames)
    windows = x.unfold(0, model.frames, 1).permute(0, 3, 1, 2)          # [W, S, N, F], oldest first
    assert len(shown) == windows.shape[0] == 160 - model.frames + 1
    local, contact, vel, source = translation.current_outputs(model, windows)
    path, want = footlock.fuse_and_lock(local, contact, vel, source)
    got = torch.stack(shown)
    assert (sixd_from_matrix(got.double()) - sixd_from_matrix(want)).abs().max() < 1e-4
    assert (torch.stack(roots) - path).abs().max() < 1e-4


def _outputs(seed, frames=31):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, frames, 22, 6, generator=g), torch.randn(1, 50, 6, 15, generator=g)


@pytest.mark.parametrize("mode", ["current", "carry", "decay"])
@pytest.mark.parametrize("spread", [False, True])
def test_live_sensed_step_equals_impose_sixd(mode, spread):
    from dualpose.model.base.rotations import quat_to_matrix
    live = sensed.LiveSensed(SITES, mode, spread)
    for seed in range(3):
        out6, window = _outputs(seed)
        q = torch.nn.functional.normalize(torch.randn(6, 4, generator=torch.Generator().manual_seed(seed)), dim=-1)
        window[0, -1, :, :9] = quat_to_matrix(q).reshape(6, 9)
        want = sensed.impose_sixd(out6, window, SITES, mode, spread)[0]
        got = live(out6[0].clone(), window[0, -1])
        assert (got - want).abs().max() < 1e-4, (mode, spread, seed)   # every 6D value, raw ones included


def test_bench_tick_smoke(capsys):
    """`bench tick --json`: its stages are the round's parts (their means add up to the step's),
    the worker's share of a core at 60 Hz is a share, and the headline keys are top level."""
    from dualpose.addon.cli import main
    capsys.readouterr()
    assert main(["bench", "tick", "--runs", "40", "--seconds", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    tick = out["tick"]
    names = [s["stage"] for s in out["stages"]]
    assert names[:2] == ["hand-over", "network"] and "foot lock" in names and names[-1] == "hand-off"
    total = sum(s["mean_us"] for s in out["stages"])
    assert 0 < total <= out["step_ms"]["mean"] * 1e3 * 1.001 + 1.0
    assert 0 < out["step_ms"]["median"] <= out["step_ms"]["p99"]
    assert 0 < out["core_share"] <= 1
    assert tick["paced"]["ticks"] == 30 and tick["matmul_peak_gflops"] > 0 and tick["traced"]


def test_bench_tick_text(capsys):
    """Without --json the report prints as text: one [tick] section with a line per stage."""
    from dualpose.addon.cli import main
    capsys.readouterr()
    assert main(["bench", "tick", "--runs", "5", "--seconds", "0.1"]) == 0
    text = capsys.readouterr().out
    assert text.count("[tick]") == 1 and "[core_share]" not in text
    assert "stage=hand-over" in text and "core_share:" in text
