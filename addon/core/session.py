"""The per-tick step of live mode, with no bpy and no threads: (state, packets) -> pose.

``LiveSession.step(now, items)`` takes what the reader threads queued (Packets and
PortEvents), groups samples into ticks (ticks.py), builds each tick's [N, 15] frame
(frames.py), runs the predictor and returns the pose to show: canonical local rotations
[J, 3, 3] ``ahead`` frames into the predicted future (latency compensation, 0..30), plus
the predicted frames for a ghost. The caller applies it and then calls ``applied(t)``,
which measures latency from each tick's completion to that moment (inference included).
"""
import collections
import time
from dataclasses import dataclass, field

import torch

from ...model.base import skeleton
from ...model.base.constants import FUTURE, RATE
from ...model.base.rotations import axis_angle_from_matrix, matrix_from_axis_angle, matrix_from_sixd
from ...model.base.stats import nearest_rank
from . import frames
from .calibration import Calibration, CalibrationError
from .protocols import PortEvent
from .rootmotion import RootMotion
from .ticks import TickAssembler

LATENCY_WINDOW = 100_000  # latencies kept for the percentiles (bounded: memory stays flat)
# A lost sensor (issue 32): the shown pose turns each joint at most this far a tick while a sensor is
# stale and for SETTLE_TICKS after it is back, so neither the stand-in input's start nor the return pops.
STEP_CAP_DEG = 30.0
SETTLE_TICKS = 30


@dataclass
class Pose:
    index: int  # tick index
    time: float  # arrival of the tick's newest sample
    complete: float
    local: torch.Tensor  # [J, 3, 3] canonical local rotations, `ahead` frames ahead
    ghost: torch.Tensor = None  # [future, J, 3, 3] predicted frames, when asked for
    pending: list = field(default_factory=list)  # completion times of the ticks this pose answers
    root: torch.Tensor = None  # [3] fused pelvis position (canonical m, floor z = 0); None: in place
    prepared: tuple = None  # (pose, ghost): the appliers' share computed off the main thread (loop.py)


def ms_percentiles(seconds):
    """{p50, p99} in ms of a sequence of durations in seconds (None when empty)."""
    if not seconds:
        return {"p50": None, "p99": None}
    return {f"p{p}": round(nearest_rank(seconds, p) * 1e3, 3) for p in (50, 99)}


class Stats:
    def __init__(self, sites):
        self.sites = list(sites)
        self.received = [0] * len(sites)
        self.applied = 0
        self.invalid = 0  # NaN/inf samples, dropped before use
        self.stale_events = 0
        self.port_losses = 0
        self.reconnects = 0
        self.warmup = 0  # ticks before the model's window filled
        self.calibrating = 0  # ticks spent in a calibration hold
        self.gaps = 0  # sensor-ticks filled with the previous sample
        self.filled = 0  # ticks shown from the prediction while a sensor was stale
        self.unfilled = 0  # ticks of a stale gap longer than the prediction reaches
        self.driven = 0  # of those, ticks shown from the network run on the live sensors (a stand-in for the stale)
        self.waiting = 0  # ticks before every sensor had sent once (nothing to hold for the others)
        self.late = 0  # ticks whose pose was never shown: skipped in a backlog or superseded
        self.latency = collections.deque(maxlen=LATENCY_WINDOW)
        self.inference = collections.deque(maxlen=LATENCY_WINDOW)  # s per network run
        self.recent = collections.deque(maxlen=600)  # the last 10 s, cheap enough for a panel redraw

    def percentile(self, p, recent=False, of=None):
        return nearest_rank(of if of is not None else self.recent if recent else self.latency, p)


class LiveSession:
    def __init__(self, predictor, sites, calibration=None, rate=RATE, ahead=0, ghost=False,
                 seq_bits=None, recorder=None, stale_after=0.1):
        self.predictor = predictor
        self.sites = list(sites)
        self.n = len(self.sites)
        self.future = getattr(predictor, "future", FUTURE)
        self.calibration = calibration or Calibration.identity(self.n)
        self.builder = frames.FrameBuilder(self.calibration, rate)
        self.ticks = TickAssembler(self.n, rate, stale_after, seq_bits=seq_bits)
        self.ahead = 0
        self.set_ahead(ahead)
        self.ghost = ghost
        self.root_motion = RootMotion()  # root translation (issue 12): "world" or "in_place"
        self.stats = Stats(self.sites)
        self.recorder = recorder
        self.messages = collections.deque(maxlen=50)  # (time, kind, text) for the UI and CLI
        self.failure = None  # a calibration that failed: its message
        self._hold = None
        self._pending = []  # completion times of ticks not yet applied
        self._last_out = None  # the model's last output, to bridge a sensor gap
        self._gap = 0  # ticks into the current gap
        self._age = 0  # ticks since _last_out was made (its frame `_age` is the forecast of now)
        self._stand_prev = {}  # stale sensor -> its stand-in orientation last tick (for its rate)
        self._shown = None  # the last shown local rotations [J, 3, 3] (the capped step starts there)
        self._settle = 0  # ticks left of the capped step after a gap
        self._segment = [skeleton.INDEX[skeleton.SITE_SEGMENT[s]] for s in self.sites]
        self._skipped = 0  # backlog ticks not fused since the last pose (root motion spans them)
        self.probe = None  # a stage clock (addon/bench/tick.py) or None

    # --- settings ---
    def set_ahead(self, k):
        self.ahead = max(0, min(int(k), self.future))

    @property
    def calibrated(self):
        return self.calibration.calibrated

    @property
    def calibrating(self):
        return self._hold is not None

    def set_calibration(self, cal, now=None):
        self.calibration = cal
        self.builder = frames.FrameBuilder(cal, 1.0 / self.builder.dt)
        self.predictor.reset()  # its window holds frames of the old calibration
        self.root_motion.reset()  # calibration sets the origin
        if self.recorder is not None and now is not None:
            self.recorder.calibration(now, cal.state())

    def calibrate(self, now=None, pose="tpose", hold=2.0, countdown=0.0, heading="mean", yaw_only=False):
        """Start a calibration: after ``countdown`` s, ``hold`` s of samples are averaged.
        now=None: the countdown starts with the first sample (a CLI run, a replay's hold).
        yaw_only: a yaw reset (each sensor's heading re-aligned, mounts kept) from a short hold."""
        from .calibration import HEADINGS, pose_locals
        pose_locals(pose)  # a bad pose name is an error now, not in 2 s
        if heading not in HEADINGS:
            raise ValueError(f"heading must be one of {HEADINGS}, not {heading!r}")
        self._hold = {"countdown": countdown, "length": hold, "start": None, "end": None, "pose": pose,
                      "heading": heading, "yaw_only": yaw_only, "quats": [[] for _ in range(self.n)],
                      "accs": [[] for _ in range(self.n)]}
        if now is not None:
            self._start_hold(now)
        self.failure = None
        self._say(now or 0.0, "calibrating", f"hold the {pose} in {countdown:g} s, for {hold:g} s")

    def _start_hold(self, now):
        h = self._hold
        h["start"] = now + h["countdown"]
        h["end"] = h["start"] + h["length"]

    def hold_left(self, now):
        """(phase, seconds left) of a running calibration, or None."""
        if self._hold is None:
            return None
        if self._hold["start"] is None:
            return "waiting", self._hold["countdown"] + self._hold["length"]
        if now < self._hold["start"]:
            return "countdown", self._hold["start"] - now
        return "hold", max(0.0, self._hold["end"] - now)

    # --- the step ---
    def step(self, now, items=(), newest_only=False):
        """Ingest queued items, run every tick that is complete; the last tick's Pose or None.
        newest_only: of a backlog of ticks, run the network on the newest only; the older ones
        enter the model's window (``predictor.append``) and count as late (inference worker)."""
        for item in items:
            if isinstance(item, PortEvent):
                self._port_event(item)
            else:
                self._ingest(item.sensor, item.sample, item.arrival)
        self._finish_hold(now)
        pose = None
        ticks = list(self.ticks.poll(now))
        for k, tick in enumerate(ticks):
            skip = newest_only and k < len(ticks) - 1 and hasattr(self.predictor, "append")
            newer = self._process(tick, skip)
            if newer is not None:
                self.stats.late += pose is not None  # a backlog: only the newest pose is shown
                pose = newer
        if pose is not None:
            pose.pending, self._pending = self._pending, []
        for ev in self.ticks.take_events():
            if ev.stale:
                self.stats.stale_events += 1
            self._say(ev.time, "stale" if ev.stale else "fresh",
                      f"{self.sites[ev.sensor]} sensor {'went quiet' if ev.stale else 'is back'}"
                      f" ({ev.gap * 1000:.0f} ms since its last sample)")
        return pose

    def applied(self, t, pose=None, flush=True):
        """``pose`` (the last step's) is on screen at time t: record its ticks' latencies.
        flush=False: the inference worker flushes the recorder on its own thread."""
        for c in (pose.pending if pose is not None else ()):
            self.stats.latency.append(t - c)
            self.stats.recent.append(t - c)
        if flush and self.recorder is not None:
            self.recorder.maybe_flush(t)

    # --- internals ---
    def _say(self, t, kind, text):
        self.messages.append((t, kind, text))
        if self.recorder is not None:
            self.recorder.event(t, kind, text)

    def _port_event(self, ev):
        if ev.kind == "lost":
            self.stats.port_losses += 1
        elif ev.kind == "reconnected":
            self.stats.reconnects += 1
            for s in ev.sensors:
                self.ticks.reset_sensor(s)
        self._say(ev.time, ev.kind, ev.message)

    def _ingest(self, s, raw, arrival):
        if not frames.finite_sample(raw):
            self.stats.invalid += 1
            return
        self.stats.received[s] += 1
        if self.recorder is not None:
            self.recorder.raw(s, arrival, raw)
        hold = self._hold
        if hold is not None and hold["start"] is None:
            self._start_hold(arrival)
        if hold is not None and hold["start"] <= arrival <= hold["end"]:
            hold["quats"][s].append(raw.quat)
            hold["accs"][s].append(raw.acc)
        device = raw.t_us * 1e-6 if raw.t_us is not None else None
        self.ticks.push(s, raw, arrival, device)

    def _finish_hold(self, now):
        hold = self._hold
        if hold is None or hold["end"] is None or now < hold["end"]:
            return
        self._hold = None
        quats = [torch.tensor(q, dtype=torch.float64).reshape(-1, 4) for q in hold["quats"]]
        try:
            if hold["yaw_only"]:
                if not self.calibrated:
                    raise CalibrationError("yaw reset: calibrate first (a yaw reset keeps the mounts)")
                if any(len(q) == 0 for q in quats):
                    raise CalibrationError("yaw reset: a sensor sent nothing during the hold")
                cal = self.calibration.reset_yaw(self.sites, quats, hold["pose"])
            else:
                cal = Calibration.from_hold(self.sites, quats,
                                            [torch.tensor(a, dtype=torch.float64).reshape(-1, 3)
                                             for a in hold["accs"]], hold["pose"], hold["heading"],
                                            hold["length"])
        except CalibrationError as exc:
            self.failure = str(exc)
            self._say(now, "error", self.failure)
            return
        self.set_calibration(cal, now)
        what = "yaw reset" if hold["yaw_only"] else f"calibrated ({hold['pose']}, heading {hold['heading']})"
        self._say(now, "calibrated", what)

    def _process(self, tick, skip=False):
        if any(s is None for s in tick.samples):
            self.stats.waiting += 1  # a sensor has not sent anything yet: nothing to hold for it
            return None
        if self._hold is not None and (self._hold["start"] is None or tick.time >= self._hold["start"]):
            self.stats.calibrating += 1
            return None
        self.stats.gaps += tick.fresh.count(False)
        frame, _ = self.builder.build(tick.samples)
        self._age += 1
        stale = self.ticks.stale
        if any(stale):
            if all(stale) or self._last_out is None:
                return self._fill(tick, frame)   # nothing live to drive the body: hold
            frame = self._stand_in(frame, stale)
            if self._gap + 1 + self.ahead <= self.future:
                return self._fill(tick, frame)   # the forecast reaches: show it
            self._fill(tick, frame, drive=True)  # beyond it: the live sensors drive the network
        else:
            self._stand_prev.clear()
            if self._gap:
                self._say(tick.time, "gap", f"sensor gap over: {min(self._gap, self.future)} frames filled by "
                          "prediction" + (f", {self._gap - self.future} driven by the other sensors"
                             if self._gap > self.future else ""))
                self._gap = 0
                self._settle = SETTLE_TICKS
        self.root_motion.observe(frame)   # at rest or not (skipped frames count too)
        if skip:  # a backlog: the frame enters the window, the network runs on a newer tick
            self.predictor.append(frame)
            self.stats.late += 1
            self._skipped += 1
            if self.recorder is not None:
                self.recorder.frame(tick.index, tick.time, frame, tick.fresh, None)
            return None
        if self.probe is not None:
            self.probe.mark("hand-over")
        t0 = time.perf_counter()
        out = self.predictor.push(frame)
        if out is not None:
            self.stats.inference.append(time.perf_counter() - t0)
        self._last_out = out
        self._age = 0
        if out is None:
            self.stats.warmup += 1
            if self.recorder is not None:
                self.recorder.frame(tick.index, tick.time, frame, tick.fresh, None)
            return None
        local = matrix_from_sixd(out[self.ahead].float())
        ghost = matrix_from_sixd(out[1:].float()) if self.ghost else None
        self.stats.applied += 1
        self._pending.append(tick.complete)
        root, local = self.root_motion.step(local, self.predictor, frames=1 + self._skipped)
        self._skipped = 0
        driven = bool(self._gap)
        if driven:
            self.stats.driven += 1
        if driven or self._settle:
            local = self._capped(local)
            self._settle = max(0, self._settle - (not driven))
        self._shown = local
        if self.recorder is not None:
            self.recorder.frame(tick.index, tick.time, frame, tick.fresh, local, root=root)
        return Pose(tick.index, tick.time, tick.complete, local, ghost, root=root)

    def _stand_in(self, frame, stale):
        """The frame with each stale sensor's row made from the network's own estimate: its segment's
        global rotation in the last output's forecast of now (frame `_age`, the last one past its
        reach), its rate from the change since the last tick, its free acceleration zero. A held
        sample would read as a limb frozen in place, which the network believes."""
        frame = frame.clone()
        out = matrix_from_sixd(self._last_out[min(self._age, self.future)].float())   # [J, 3, 3] local
        for s, gone in enumerate(stale):
            if not gone:
                continue
            j, r = self._segment[s], None
            while j >= 0:   # the global rotation: the product of the locals from the root down
                r = out[j] if r is None else out[j] @ r
                j = skeleton.PARENTS[j]
            prev = self._stand_prev.get(s)
            frame[s, :9] = r.reshape(9)
            frame[s, 9:12] = 0.0
            frame[s, 12:] = 0.0 if prev is None else axis_angle_from_matrix(prev.T @ r) * (1.0 / self.builder.dt)
            self._stand_prev[s] = r
        return frame

    def _capped(self, local):
        """local with each joint turned at most STEP_CAP_DEG from the last shown pose (toward it)."""
        if self._shown is None:
            return local
        prev = self._shown.to(local.dtype)
        rel = axis_angle_from_matrix(prev.transpose(-1, -2) @ local)
        angle = rel.norm(dim=-1, keepdim=True)
        cap = STEP_CAP_DEG * 3.141592653589793 / 180.0
        if float(angle.max()) <= cap:
            return local
        return prev @ matrix_from_axis_angle(rel * (cap / angle.clamp(min=cap)))

    def _fill(self, tick, frame, drive=False):
        """A stale sensor: show the last prediction's next frame instead of inventing input, for up
        to `future` frames (the frame, its stale rows a stand-in, enters the model's window); past
        that (drive=True) count the tick and let the network run on it (_process); with no live
        sensor, or no prediction yet, the gap is reported and the pose held."""
        self._gap += 1
        filled = self._last_out is not None and self._gap + self.ahead <= self.future
        if self._gap == self.future + 1:
            self._say(tick.time, "gap", f"sensor gap longer than {self.future} frames: not filled by prediction"
                      + ("; the other sensors drive the body" if drive else ""))
        if not filled:
            self.stats.unfilled += 1
            if not drive and self.recorder is not None:
                self.recorder.frame(tick.index, tick.time, frame, tick.fresh, None)
            return None
        if hasattr(self.predictor, "append"):   # the window stays continuous for when the network runs again
            self.predictor.append(frame)
        local = matrix_from_sixd(self._last_out[self._gap + self.ahead].float())
        self.stats.filled += 1
        self.stats.applied += 1
        self._pending.append(tick.complete)
        root, local = self.root_motion.step(local)
        self._shown = local
        if self.recorder is not None:
            self.recorder.frame(tick.index, tick.time, frame, tick.fresh, local, filled=True,
                                root=root)
        return Pose(tick.index, tick.time, tick.complete, local, None, root=root)

    # --- report ---
    def summary(self, recent=False):
        """The CLI's JSON: exactly these keys. recent: latency over the last 10 s only (panel)."""
        p50, p99 = self.stats.percentile(50, recent), self.stats.percentile(99, recent)
        return {
            "frames_received": dict(zip(self.sites, self.stats.received, strict=True)),
            "frames_applied": self.stats.applied,
            "frames_dropped": self.dropped(),
            "stale_events": self.stats.stale_events,
            "latency_ms": {"p50": None if p50 is None else round(p50 * 1e3, 3),
                           "p99": None if p99 is None else round(p99 * 1e3, 3)},
            "inference_ms": ms_percentiles(self.stats.inference),
            "late": self.stats.late,
            "calibrated": self.calibrated,
        }

    def dropped(self):
        """Samples DualPose received but discarded (invalid, backlog overflow, realignment) and
        ticks whose pose came too late to show (``late``). (Decimating a faster-than-60 Hz
        sensor is rate conversion, reported in details().)"""
        return self.stats.invalid + sum(self.ticks.overflow) + sum(self.ticks.realigned) + self.stats.late

    def details(self):
        s, t = self.stats, self.ticks
        return {"invalid": s.invalid, "overflow": sum(t.overflow), "realigned": sum(t.realigned),
                "resampled": sum(t.resampled), "lost_by_device": sum(t.lost), "gaps": s.gaps,
                "filled": s.filled, "unfilled": s.unfilled, "driven": s.driven,
                "warmup": s.warmup, "calibrating": s.calibrating, "waiting": s.waiting,
                "port_losses": s.port_losses,
                "reconnects": s.reconnects, "ticks": t.index}
