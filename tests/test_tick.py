"""The live tick's cheaper forms (issue 24): the same poses as eval's offline path, the live
output steps equal to PoseModel's, and `bench tick`'s figures against an explicit clock.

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


@pytest.mark.slow   # 3-6 s: the fast tier stays under 3 minutes
def test_bench_tick_smoke(capsys):
    """`bench tick --json` on the real worker: its stages are the round's parts (their means add up
    to the step's), both phases are timed, and the headline keys are top level."""
    from dualpose.addon.cli import main
    capsys.readouterr()
    assert main(["bench", "tick", "--runs", "40", "--seconds", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    tick = out["tick"]
    names = [s["stage"] for s in out["stages"]]
    assert names[:2] == ["hand-over", "network"] and "foot lock" in names and names[-1] == "hand-off"
    assert [s["stage"] for s in tick["paced"]["stages"]] == names   # the paced rounds run the same stages
    total = sum(s["mean_us"] for s in out["stages"])
    assert 0 < total <= out["step_ms"]["mean"] * 1e3 * 1.001 + 1.0
    assert out["step_ms"]["median"] > 0 and tick["paced"]["step_ms"]["median"] > 0
    assert tick["matmul_peak_gflops"] > 0 and tick["traced"]


# A round of the fake rig below: each stage's (wall, CPU) seconds in round k. The network's
# wall time varies from round to round and part of it is not the thread's CPU (a wait).
def _scripted(k):
    return [("hand-over", 20e-6, 20e-6), ("network", (400 + 37 * (k % 11)) * 1e-6, 300e-6),
            ("foot lock", 15e-6, 15e-6), ("hand-off", 5e-6 * (1 + k % 3), 5e-6 * (1 + k % 3))]


def test_bench_tick_figures_on_an_explicit_clock(monkeypatch):
    """bench_tick's arithmetic on a fake clock (its perf_counter, thread_time and sleep) and a
    fake rig whose rounds take scripted times: the step and stage statistics are those of the
    scripted samples, the 60 Hz part paces n = seconds x 60 rounds into n / 60 s, and the core
    share is the rounds' CPU time over that wall time."""
    import types

    from dualpose.addon.bench import infer, tick
    clock = {"wall": 0.0, "cpu": 0.0}

    def sleep(s):
        assert s > 0
        clock["wall"] += s
    monkeypatch.setattr(tick, "time", types.SimpleNamespace(
        perf_counter=lambda: clock["wall"], thread_time=lambda: clock["cpu"], sleep=sleep))
    monkeypatch.setattr(infer, "_peak", lambda threads: 100.0)
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)   # the suite's threads stay as they are

    class Rig:
        rounds = 0

        def __init__(self, model, pose):
            self.probe, self.model, self.traced, self.applier = tick.Stages(), "fake", True, None

        def round(self, keep=True):
            self.probe.start()
            for name, wall, cpu in _scripted(Rig.rounds):
                clock["wall"] += wall
                clock["cpu"] += cpu
                self.probe.mark(name)
            Rig.rounds += 1
            return self.probe.stop(keep)
    monkeypatch.setattr(tick, "Rig", Rig)
    runs, seconds = 41, 0.5
    out = tick.bench_tick(runs=runs, seconds=seconds)
    warm, n = 120, int(seconds * 60)
    assert Rig.rounds == warm + runs + n and out["paced"]["ticks"] == n
    back = range(warm, warm + runs)   # the rounds timed back to back, after the warm-up

    def stats(xs):   # median, nearest-rank p99 (the higher sample), mean
        t = torch.tensor(xs, dtype=torch.float64)
        return float(torch.quantile(t, 0.5)), float(torch.quantile(t, 0.99, interpolation="higher")), float(t.mean())
    step = stats([sum(w for _, w, _ in _scripted(k)) for k in back])
    assert [out["step_ms"][key] for key in ("median", "p99", "mean")] == pytest.approx(
        [v * 1e3 for v in step], abs=1e-4)
    assert [s["stage"] for s in out["stages"]] == ["hand-over", "network", "foot lock", "hand-off"]
    for i, s in enumerate(out["stages"]):
        want = stats([_scripted(k)[i][1] for k in back])
        assert [s["median_us"], s["p99_us"], s["mean_us"]] == pytest.approx([v * 1e6 for v in want], abs=0.06), s
    # The 60 Hz part: every round starts on its period, so n rounds take n / 60 s, and the
    # worker's share of a core is the rounds' CPU seconds over them.
    paced = range(warm + runs, warm + runs + n)
    cpu = sum(c for k in paced for _, _, c in _scripted(k))
    assert out["paced"]["seconds"] == round(n / 60, 2)
    assert out["core_share"] == pytest.approx(cpu / (n / 60), abs=1e-4)
    assert out["step_frame_share"] == pytest.approx(step[0] * 60, abs=1e-4)
    assert out["matmul_peak_gflops"] == 100.0
    assert out["step_as_peak_mflop"] == pytest.approx(step[0] * 1e3 * 100, abs=0.01)   # ms x GFLOP/s = MFLOP


@pytest.mark.slow   # 3-6 s: the fast tier stays under 3 minutes
def test_bench_tick_text(capsys):
    """Without --json the report prints as text: one [tick] section with a line per stage."""
    from dualpose.addon.cli import main
    capsys.readouterr()
    assert main(["bench", "tick", "--runs", "5", "--seconds", "0.1"]) == 0
    text = capsys.readouterr().out
    assert text.count("[tick]") == 1 and "[core_share]" not in text
    assert "stage=hand-over" in text and "core_share:" in text
