"""Inference off the main thread (issue 11): the worker's ordering and dropping with explicit
clocks, stop/start and unplug while an inference is in flight, bpy only on the main thread,
and the folded network giving the plain module's outputs on the bundled checkpoint.
"""
import queue
import sys
import threading

import bpy
import pytest
import torch
from dualpose.addon.blender import avatar, live
from dualpose.addon.core import loop, portmap, session
from dualpose.addon.core.devices.emulator import Emulator
from dualpose.addon.core.protocols import Packet, PortEvent, RawSample
from dualpose.addon.core.worker import InferenceWorker
from dualpose.model.base import skeleton
from dualpose.model.base.rotations import sixd_from_matrix
from rig_families import FAMILIES, mixamo_names

SITES = list(skeleton.layout(6))
G = 9.80665
WAIT = 10.0  # an upper bound for a thread to answer, never a sleep


pytestmark = pytest.mark.usefixtures("registered")


def raw():
    return RawSample((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, G), (0.0, 0.0, 0.0))


def tick_items(k):
    """Six samples of tick k, arriving at k/60."""
    return [Packet(i, raw(), k / 60) for i in range(6)]


class Counting:
    """Output n (1-based push count) is n degrees about z at every joint; `append` counts too.
    gate: a threading.Event each push waits on (an inference held in flight)."""
    future = 30

    def __init__(self, gate=None):
        self.pushes = self.appends = 0
        self.gate, self.entered = gate, threading.Event()
        self.threads = set()

    def reset(self):
        pass

    def append(self, frame):
        self.appends += 1

    def push(self, frame):
        self.threads.add(threading.current_thread().name)
        self.pushes += 1
        if self.gate is not None:
            self.entered.set()
            assert self.gate.wait(WAIT)
        a = torch.tensor(float(self.pushes)).deg2rad()
        m = torch.tensor([[a.cos(), -a.sin(), 0.0], [a.sin(), a.cos(), 0.0], [0.0, 0.0, 1.0]])
        return sixd_from_matrix(m).expand(31, 22, 6)


def angle(pose):
    return round(float(torch.atan2(pose.local[0, 1, 0], pose.local[0, 0, 0]).rad2deg()), 3)


# --- ordering and dropping, explicit clocks ---------------------------------------------------

def test_worker_publishes_in_order_and_drops_superseded_results():
    pred = Counting()
    s = session.LiveSession(pred, SITES)
    w = InferenceWorker(s, queue.Queue(), clock=lambda: pytest.fail("the test gives every time"))
    assert w.take() is None
    first = w.process(tick_items(0), now=0.0)
    assert w.take() is first and angle(first) == 1.0 and w.take() is None
    # Two results before the main thread takes one: the older is dropped, counted, never shown.
    w.process(tick_items(1), now=1 / 60)
    newer = w.process(tick_items(2), now=2 / 60)
    assert w.superseded == 1 and s.stats.late == 1
    got = w.take()
    assert got is newer and angle(got) == 3.0 and got.index == 2
    # Latency is measured for what was shown only: tick 2 completed at 2/60, shown at 2/60 + 5 ms.
    s.applied(2 / 60 + 0.005, got)
    assert s.stats.latency[-1] == pytest.approx(0.005)
    assert s.dropped() == 1 and s.summary()["late"] == 1


def test_a_backlog_runs_the_network_once_on_the_newest_tick():
    pred = Counting()
    s = session.LiveSession(pred, SITES)
    w = InferenceWorker(s, queue.Queue(), clock=lambda: 0.0)
    items = [p for k in range(4) for p in tick_items(k)]  # four ticks queued at once (a stall)
    pose = w.process(items, now=4 / 60)
    assert pred.pushes == 1 and pred.appends == 3 and pose.index == 3
    assert s.stats.late == 3 and s.stats.applied == 1
    assert len(s.stats.inference) == 1


def test_the_worker_prepares_the_rig_pose_and_the_timer_only_writes_it():
    # The bones' basis rotations are computed on the worker (prepare: pure torch) and published
    # with the pose; the main thread's apply writes them, and poses the rig exactly as it would
    # have computing them itself.
    from dualpose.addon.blender.keying import Applier
    bpy.ops.wm.read_factory_settings(use_empty=True)
    applier = Applier(avatar.build_avatar(mesh=False))
    s = session.LiveSession(Counting(), SITES)
    lp = loop.LiveLoop(s, {}, "witmotion", applier=applier)
    w = InferenceWorker(s, queue.Queue(), clock=lambda: 0.0, prepare=lp._prepare)
    done = threading.Thread(target=w.process, args=(tick_items(0), 1 / 60))
    done.start()
    done.join(WAIT)
    pose = w.take()
    assert pose.prepared[1] is None  # no ghost
    lp._apply(pose)
    # Blender's own evaluation of what the timer wrote is the network's pose put through FK
    # (the reference: canonical global rotations, not the fold that prepared the bases).
    from dualpose.addon.blender import rig
    from dualpose.model.base import retarget
    bpy.context.view_layer.update()
    b, world, eye = applier.binding, rig.world_matrix(applier.obj), torch.eye(4, dtype=torch.float64)
    mats = torch.stack([world @ rig.to_tensor(applier.obj.pose.bones[n].matrix) if n else eye for n in b.bones])
    got = b.retarget.global_rotations(mats[None, :, :3, :3])[0]
    want = retarget.to_global(pose.local.double())
    mapped = [j for j, n in enumerate(b.bones) if n]
    assert (got[mapped] - want[mapped]).abs().max() < 1e-5
    written = [tuple(pb.rotation_quaternion) for pb in applier.posed]
    applier.reset()
    applier.apply(pose.local)
    assert [tuple(pb.rotation_quaternion) for pb in applier.posed] == written
    assert any(abs(q[0]) < 1 - 1e-6 for q in written)  # the 1-degree turns moved the bones


class Walking(Counting):
    """The rest pose, both feet in the air and the root moving at 1 m/s along -y (heading frame)."""

    def push(self, frame):
        super().push(frame)
        self.root_out = (torch.zeros(31, 2), torch.tensor([0.0, -1.0, 0.0]).expand(31, 3))
        return sixd_from_matrix(torch.eye(3)).expand(31, 22, 6)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_live_posing_on_every_rig_family(family, scene, mocap):
    """What the worker prepares (Applier.prepare, the fold on floats) poses every rig family as
    Blender evaluates it: each mapped bone's world rotation is the canonical pose through FK."""
    from dualpose.addon.blender import mocap as mocap_io
    from dualpose.addon.blender import rig
    from dualpose.addon.blender.binding import Binding
    from dualpose.addon.blender.keying import Applier
    from dualpose.model.base import retarget
    from dualpose.model.base.rotations import matrix_from_axis_angle
    obj, _ = mocap_io.import_bvh(mocap / FAMILIES[family])
    if family == "mixamo_named":
        mixamo_names(obj)
    Binding(obj)   # a rest that is not a T-pose (CC3, Bandai, ACCAD): the reference is taken now and kept
    obj.animation_data_clear()   # the pose the applier writes, not the imported action's
    applier = Applier(obj)
    g = torch.Generator().manual_seed(5)
    local = matrix_from_axis_angle(0.5 * torch.randn(22, 3, generator=g, dtype=torch.float64)).float()
    applier.apply(local, applier.prepare(local))
    bpy.context.view_layer.update()
    b, world, eye = applier.binding, rig.world_matrix(obj), torch.eye(4, dtype=torch.float64)
    mats = torch.stack([world @ rig.to_tensor(obj.pose.bones[n].matrix) if n else eye for n in b.bones])
    got = b.retarget.global_rotations(mats[None, :, :3, :3])[0]
    want = retarget.to_global(local.double())
    # A bone that plays two joints (a short spine: Daz's and Bandai's chest) can take one world
    # rotation: the deeper joint's.
    mapped = sorted({n: j for j, n in enumerate(b.bones) if n}.values())
    err = (got - want).abs().amax((-1, -2))
    bad = {skeleton.JOINTS[j]: (b.bones[j], round(float(err[j]), 3)) for j in mapped if err[j] > 1e-5}
    assert len(mapped) >= 15 and not bad, (family, bad, [b.bones[j] for j in mapped])


def test_root_motion_spans_a_backlog():
    # Fused every tick or once per backlog of four, the root covers the same ground: 4 frames at
    # 1 m/s between two poses four ticks apart (the velocity term spans the skipped frames).
    every = session.LiveSession(Walking(), SITES)
    a = every.step(1 / 60, tick_items(0))
    b = every.step(5 / 60, [p for k in range(1, 5) for p in tick_items(k)])
    s = session.LiveSession(Walking(), SITES)
    w = InferenceWorker(s, queue.Queue(), clock=lambda: 0.0)
    c = w.process(tick_items(0), now=1 / 60)
    assert w.take() is c
    d = w.process([p for k in range(1, 5) for p in tick_items(k)], now=5 / 60)
    assert s.stats.late == 3 and every.stats.late == 3  # either way only the newest pose is shown
    step = torch.tensor([0.0, -4.0 / 60, 0.0], dtype=torch.float64)
    assert torch.allclose(b.root - a.root, step) and torch.allclose(d.root - c.root, step)


def test_session_step_runs_every_tick_without_the_worker():
    # The network runs on every tick of a backlog; only the newest pose is shown, the older
    # two are counted late (a backlog of poses is never played out behind time).
    pred = Counting()
    s = session.LiveSession(pred, SITES)
    items = [p for k in range(3) for p in tick_items(k)]
    pose = s.step(3 / 60, items)
    assert pred.pushes == 3 and pred.appends == 0 and len(pose.pending) == 3
    assert pose.index == 2 and s.stats.applied == 3 and s.stats.late == 2 and s.dropped() == 2


# --- stop/start and unplug while an inference is in flight --------------------------------------

def _loop(pred, tmp_path=None):
    from dualpose.addon.core.take import TakeWriter
    rec = TakeWriter(tmp_path / "w.take", SITES) if tmp_path is not None else None
    s = session.LiveSession(pred, SITES, recorder=rec)
    return loop.LiveLoop(s, {}, "witmotion", worker=True, threads=0)


def test_headless_run_ends_after_the_take_it_waits_for(monkeypatch):
    import time
    import types
    now = [1000.0]

    def monotonic():   # the loop's clock, explicit: 1 ms per reading, whatever the machine's load
        now[0] += 0.001
        return now[0]
    monkeypatch.setattr(loop, "time", types.SimpleNamespace(monotonic=monotonic, perf_counter=time.perf_counter,
                                                            sleep=time.sleep))
    ended = threading.Event()
    ended.set()   # the replayed take already ended: pump DRAIN_S more, not the 60 s asked for
    lp = _loop(Counting())
    t0 = monotonic()
    lp.run_headless(60.0, until=ended)
    assert loop.DRAIN_S <= now[0] - t0 < loop.DRAIN_S + 0.05 and not lp.running


@pytest.fixture
def clock(monkeypatch):
    """The loop's and its worker's clock, explicit: [seconds], set by the test. A tick's packets
    arrive at k/60 and are stepped a millisecond later, however long the threads take to answer
    (WAIT only bounds a hang), so no sensor goes stale and no tick realigns by the host's clock."""
    import functools
    import time
    import types
    now = [0.0]
    monkeypatch.setattr(loop, "time", types.SimpleNamespace(monotonic=lambda: now[0], perf_counter=time.perf_counter,
                                                            sleep=time.sleep))
    monkeypatch.setattr(loop, "InferenceWorker", functools.partial(InferenceWorker, clock=lambda: now[0]))
    return now


def _queue_tick(lp, clock, k):
    clock[0] = k / 60 + 0.001
    for it in tick_items(k):
        lp.queue.put(it)


def test_stop_while_an_inference_is_in_flight_then_start_again(tmp_path, clock):
    gate = threading.Event()
    pred = Counting(gate)
    lp = _loop(pred, tmp_path)
    _queue_tick(lp, clock, 0)   # queued before the worker starts: its first round has the whole tick
    lp.open()
    try:
        assert pred.entered.wait(WAIT)          # the worker is inside the network now
        stopper = threading.Thread(target=lp.stop)
        stopper.start()
        gate.set()                              # the inference finishes; stop() joins after it
        stopper.join(WAIT)
        assert not stopper.is_alive() and not lp.running and not lp.worker.alive()
        assert lp.take is not None and int(lp.take["posed"].sum()) == 1  # recorded before the close
        # Start again: a fresh worker thread on the same session, the next tick its next pose.
        pred.gate = None
        lp.open()
        _queue_tick(lp, clock, 1)
        assert lp.worker.wait(WAIT)
        pose = lp.pump()
        assert pose is not None and angle(pose) == 2.0 and pred.pushes == 2   # the same predictor, counting on
    finally:
        gate.set()
        lp.stop()
    assert pred.threads == {"dualpose-infer"}


def test_unplug_while_an_inference_is_in_flight(clock):
    gate = threading.Event()
    pred = Counting(gate)
    lp = _loop(pred)
    _queue_tick(lp, clock, 0)   # as above: one whole tick in the first round
    lp.open()
    try:
        assert pred.entered.wait(WAIT)
        lp.queue.put(PortEvent("/dev/imu2", "lost", "unplugged", 0.01, (2,)))
        gate.set()
        assert lp.worker.wait(WAIT)
        assert angle(lp.pump()) == 1.0
        # The loss reaches the session on the worker's next round; the loop keeps running.
        lp.queue.put(PortEvent("/dev/imu2", "reconnected", "back", 0.02, (2,)))
        _queue_tick(lp, clock, 1)
        assert lp.worker.wait(WAIT)
        assert angle(lp.pump()) == 2.0 and lp.running and lp.fatal is None and lp.worker.error is None
        assert lp.session.stats.port_losses == 1 and lp.session.stats.reconnects == 1
    finally:
        gate.set()
        lp.stop()


def test_a_worker_error_reaches_the_main_thread(clock):
    class Broken(Counting):
        def push(self, frame):
            raise RuntimeError("boom")
    lp = _loop(Broken())
    _queue_tick(lp, clock, 0)   # as above: one whole tick in the first round
    lp.open()
    try:
        assert lp.worker.wait(WAIT)
        with pytest.raises(RuntimeError, match="boom"):
            lp.pump()
    finally:
        lp.stop()


# --- bpy only on the main thread ---------------------------------------------------------------

class _MainOnly:
    """Stands in for bpy (or a pose bone): every attribute access records the thread."""

    def __init__(self, target, log):
        object.__setattr__(self, "_t", target)
        object.__setattr__(self, "_log", log)

    def _check(self):
        self._log.append(threading.current_thread() is threading.main_thread())

    def __getattr__(self, name):
        self._check()
        return getattr(self._t, name)

    def __setattr__(self, name, value):
        self._check()
        setattr(self._t, name, value)


@pytest.mark.slow
def test_no_bpy_call_off_the_main_thread(monkeypatch, tmp_path):
    """A live run with the worker and the real (bundled) network over WitMotion ptys: every
    module-level `bpy` of the extension and every pose bone the applier writes is wrapped
    to record the calling thread; all of them must be the main thread."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = avatar.build_avatar(mesh=False)
    log = []
    for name, mod in list(sys.modules.items()):
        if name.startswith("dualpose") and getattr(mod, "bpy", None) is bpy:
            monkeypatch.setattr(mod, "bpy", _MainOnly(bpy, log))
    frames = [[((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, G), (0.0, 0.0, 0.1))] * 6] * 150
    emu = Emulator(frames, "witmotion", per_sensor_ports=True, rate=60.0)
    paths = emu.open()
    predictor, _, name = live.predictor_for(SITES)
    lp = live.make_loop(SITES, portmap.bind(SITES, paths, "witmotion"), "witmotion", obj=obj,
                        predictor=predictor, model=name, take_path=tmp_path / "t.take")
    lp.applier.pose_bones = [_MainOnly(pb, log) for pb in lp.applier.pose_bones]
    lp.applier.posed = [_MainOnly(pb, log) for pb in lp.applier.posed]
    lp.open()
    emu.start()
    try:
        summary = lp.run_headless(150 / 60 + 30, until=emu.finished)
    finally:
        emu.stop()
    assert summary["frames_applied"] > 40 and summary["model"].endswith("dualpose.pt")
    assert summary["inference_ms"]["p50"] is not None and summary["main_thread_ms"]["p99"] is not None
    assert log and all(log), f"{log.count(False)} of {len(log)} bpy accesses off the main thread"


# --- the folded network: the plain module's outputs on today's checkpoint -------------------------

def _window(frames=80, seed=0):
    from dualpose.model.base.rotations import quat_to_matrix
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(frames, 6, 15, generator=g)
    q = torch.nn.functional.normalize(torch.randn(frames, 6, 4, generator=g), dim=-1)
    x[..., :9] = quat_to_matrix(q.double()).float().reshape(frames, 6, 9)
    return x


def test_fast_network_equals_the_plain_module_on_the_bundled_checkpoint():
    from dualpose.addon.blender import sources
    from dualpose.model.network.fastnet import FastPoseModel, FrameCache
    from dualpose.model.network.streaming import FastStreamingPredictor, StreamingPredictor
    model, _ = sources.load_checkpoint()
    x = _window()
    assert FrameCache.exact(model)
    with torch.inference_mode():
        ref = model(torch.stack([x[:50], x[10:60]]))
    assert torch.allclose(FastPoseModel(model)(torch.stack([x[:50], x[10:60]])), ref, atol=1e-4)
    plain, fast = StreamingPredictor(model), FastStreamingPredictor(model)
    assert fast.incremental and fast.traced   # the tick runs as one traced graph
    compared = 0
    for t in range(x.shape[0]):
        a, b = plain.push(x[t]), fast.push(x[t])
        assert (a is None) == (b is None)
        if a is not None:
            assert torch.allclose(a, b, atol=1e-4), (t, (a - b).abs().max())
            with torch.inference_mode():   # the root branch, folded and traced, as the module
                _, contact, vel = model.forward_root(x[t - 49:t + 1].unsqueeze(0))
            assert torch.allclose(fast.root_out[0], contact[0], atol=1e-5)
            assert torch.allclose(fast.root_out[1], vel[0], atol=1e-4)
            compared += 1
    assert compared == 31


def test_a_trace_that_would_freeze_a_value_dependent_branch_is_not_used():
    """tracing.traced checks the graph against the function on every example: a branch on a
    value (frozen by the trace) differs on one of them, so the function itself is kept."""
    from dualpose.model.base.tracing import traced

    def branchy(x):
        return (x * 2,) if bool(x.sum() > 0) else (x + 1,)

    def plain(x):
        return (x * 2 + 1,)

    up, down = (torch.ones(3),), (-torch.ones(3),)
    fn, ok = traced(branchy, [up, down])
    assert fn is branchy and not ok
    fn, ok = traced(plain, [up, down])
    assert ok and fn is not plain and torch.equal(fn(*down)[0], plain(*down)[0])


def test_fast_network_falls_back_when_the_normalisation_is_not_the_heading_one():
    from dualpose.model.network.networks import model_config
    from dualpose.model.network.posemodel import PoseModel
    from dualpose.model.network.streaming import FastStreamingPredictor, StreamingPredictor
    torch.manual_seed(0)
    model = PoseModel(model_config(layers=1, hidden=16, basis=4), SITES).eval()
    model.normalise = lambda x: ((x - model.mean) / model.std * 0.5, None)  # not what FrameCache splits
    fast, plain = FastStreamingPredictor(model), StreamingPredictor(model)
    assert not fast.incremental
    x = _window(60, seed=1)
    for t in range(60):
        a, b = plain.push(x[t]), fast.push(x[t])
    assert torch.allclose(a, b, atol=1e-5)
