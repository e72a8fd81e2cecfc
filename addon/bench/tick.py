"""`dualpose bench tick`: the inference worker's step, stage by stage.

One LiveSession with the bundled model (or the checkpoint given) on an InferenceWorker, fed the
bundled synthetic take as six sensors' packets (looped), the default avatar's rig pose prepared
as live prepares it when bpy is importable. Each round is what the worker thread runs: take the
readers' packets off the queue, step the session, prepare and publish the pose. A stage clock
(``Stages``) marks the end of each stage, so the stages of a round add up to the round:

hand-over (queue, ticks, the frame) · network (traced, root branch included) · sensed · anchor ·
hinge · filter · tracker (with the 6D to matrices before it) · foot lock · hand-off (the rig's
basis rotations, the slot).

Measured back to back (``runs`` rounds) and at a 60 Hz pace (``seconds``), where ``core_share``
is the worker's CPU time (time.thread_time) over the wall time. ``matmul_peak_gflops`` is a
1024x1024 fp32 matmul on the same single thread, before and after, so the figures read as
ratios on any machine.
"""
import queue
import statistics
import time

from ...model.base.constants import RATE
from ...model.base.dataset import ACC, GYRO, ROT
from ...model.base.stats import nearest_rank

STAGES = ("hand-over", "network", "sensed", "anchor", "hinge", "filter", "tracker", "foot lock", "hand-off")


class Stages:
    """A stage clock: ``start()`` a round, ``mark(name)`` at the end of each stage."""

    def __init__(self):
        self.rounds = []
        self._marks = None

    def start(self):
        self._marks = [("", time.perf_counter())]

    def mark(self, name):
        if self._marks is not None:
            self._marks.append((name, time.perf_counter()))

    def stop(self, keep=True):
        marks, self._marks = self._marks, None
        if keep and marks and len(marks) > 1:
            self.rounds.append({name: t - marks[k][1] for k, (name, t) in enumerate(marks[1:])})
        return marks[-1][1] - marks[0][1] if marks else 0.0


def _stats(xs):
    xs = sorted(xs)
    if not xs:
        return {"median": None, "p99": None, "mean": None}
    return {"median": round(statistics.median(xs) * 1e6, 1),
            "p99": round(nearest_rank(xs, 99) * 1e6, 1),
            "mean": round(statistics.fmean(xs) * 1e6, 2)}


def _summary(probe, steps):
    names = [s for s in STAGES if any(s in r for r in probe.rounds)]
    names += sorted({n for r in probe.rounds for n in r} - set(names))
    stages = [{"stage": n, **{f"{k}_us": v for k, v in _stats([r.get(n, 0.0) for r in probe.rounds]).items()}}
              for n in names]
    st = _stats(steps)
    return stages, {"median": None if st["median"] is None else round(st["median"] / 1e3, 4),
                    "p99": None if st["p99"] is None else round(st["p99"] / 1e3, 4),
                    "mean": None if st["mean"] is None else round(st["mean"] / 1e3, 4)}


def _packets(sites):
    """Each tick's six (quat, acc, gyro) readings of the bundled take, as its sensors report them."""
    import torch

    from ..core import paths
    from ..core.sim import emulate
    take = torch.load(paths.bundled("demo_take.pt"), weights_only=True)
    imu = take["imu"][:, [take["sites"].index(s) for s in sites]].double()
    return emulate.sensor_readings(imu[..., ROT].reshape(*imu.shape[:2], 3, 3), imu[..., ACC], imu[..., GYRO])


class Rig:
    """The session, worker and (with bpy) the avatar's Applier, wired as a live run wires them."""

    def __init__(self, model=None, pose=True):
        from ...model.base import skeleton
        from ..blender import live
        from ..core.session import LiveSession
        from ..core.worker import InferenceWorker
        self.sites = list(skeleton.layout(6))
        predictor, _, self.model = live.predictor_for(self.sites, model)
        self.session = LiveSession(predictor, self.sites)
        self.applier = None
        if pose:
            try:
                from ..blender import avatar, keying, sources
                sources.empty_scene(fps=int(RATE))
                self.applier = keying.Applier(avatar.build_avatar())
            except ImportError:   # no bpy: the hand-off is the slot alone
                self.applier = None
        prepare = None if self.applier is None else (lambda p: setattr(p, "prepared", (self.applier.prepare(p.local),
                                                                                       None)))
        self.inbox = queue.Queue()
        self.worker = InferenceWorker(self.session, self.inbox, prepare=prepare)
        self.readings = _packets(self.sites)
        self.k = 0
        self.probe = Stages()
        self.session.probe = self.worker.probe = predictor.probe = self.probe
        self.session.root_motion.live.probe = self.probe
        self.traced = getattr(predictor, "traced", False)

    def round(self, keep=True):
        """One worker round on the next tick's packets -> its seconds (the stages kept in probe)."""
        from ..core.protocols import Packet, RawSample
        fr = self.readings[self.k % len(self.readings)]
        now = self.k / RATE
        self.k += 1
        for i, r in enumerate(fr):
            self.inbox.put(Packet(i, RawSample(*r), now))
        self.probe.start()
        self.worker.process(self.worker._drain(), now=now + 1e-3)
        seconds = self.probe.stop(keep)
        self.worker.take()   # the main thread's share: not the worker's
        return seconds


def bench_tick(runs=600, seconds=5.0, model=None, pose=True, threads=1):
    """{step_ms, core_share, stages, ...}: the worker's round back to back and at 60 Hz."""
    import torch

    from .infer import _peak
    before = _peak(threads)
    torch.set_num_threads(threads)   # as live runs the worker
    rig = Rig(model, pose)
    for _ in range(120):   # the window fills (50), the graphs settle, the feet plant
        rig.round(keep=False)
    steps = [rig.round() for _ in range(runs)]
    stages, step = _summary(rig.probe, steps)
    rig.probe.rounds = []
    paced, period = [], 1 / RATE
    t0 = time.perf_counter()
    c0 = time.thread_time()
    n = max(1, int(seconds * RATE))
    for k in range(n):
        paced.append(rig.round())
        wait = t0 + (k + 1) * period - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    paced_stages, paced_step = _summary(rig.probe, paced)
    after = _peak(threads)
    torch.set_num_threads(threads)
    peak = (before + after) / 2
    return {
        "model": rig.model, "traced": rig.traced, "posed": rig.applier is not None, "torch_threads": threads,
        "runs": runs, "step_ms": step, "stages": stages,
        "paced": {"ticks": n, "seconds": round(wall, 2), "step_ms": paced_step, "stages": paced_stages},
        "core_share": round(min(1.0, cpu / wall), 4), "frame_ms": round(1000 / RATE, 3),
        "step_frame_share": round(step["median"] / (1000 / RATE), 4),
        "matmul_peak_gflops": round(peak, 1), "matmul_peak_before_after": [round(before, 1), round(after, 1)],
        # the step's median in matmul work: the MFLOP the peak does in that time (a machine-free size)
        "step_as_peak_mflop": round(step["median"] * peak, 2),
    }
