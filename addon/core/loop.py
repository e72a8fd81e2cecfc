"""The main-thread driver: readers fill a queue, the step drains it and the pose is applied.

One LiveLoop at a time (``current()``). In Blender, ``start(bpy.app.timers)`` registers a
timer callback; ``stop()`` unregisters it, so no timer is left behind. The CLI calls
``run_headless(seconds)``, which pumps the very same ``pump()`` in a plain loop. The timer
polls faster than 60 Hz because ticks are event-driven: a tick is handled as soon as it is
complete, and a 60 Hz timer would add up to a frame of waiting.

With ``worker=True`` (the default) the session's compute (ticks, frames, the network) runs
on an InferenceWorker thread (worker.py) and ``pump()`` only takes the newest finished pose
and applies it: the main thread never waits for inference. ``main_thread_ms`` times each
pump (what a bpy timer callback holds Blender's main thread for).
"""
import collections
import contextlib
import hashlib
import math
import queue
import sys
import time

from ...model.base.errors import DualPoseError
from . import protocols
from .devices import ports as devports
from .readers import PortReader
from .session import ms_percentiles
from .worker import InferenceWorker

POLL_S = 1.0 / 240.0
DRAIN_S = 0.4   # run_headless(until=...): pumping on after a replayed take ends, for its last ticks
SWITCH_S = 0.0005
_current = None
_last = None


def current():
    return _current


def last_stopped():
    """The loop that stopped last (its ``fatal`` says why, if it stopped itself)."""
    return _last


class LiveLoop:
    """``bindings`` {port: sensors} (bindings.bind), ``session`` a LiveSession, ``applier`` an
    apply.Applier or None (headless benchmarks), ``ghost`` a second Applier for the prediction."""

    def __init__(self, session, bindings, protocol, baud=None, applier=None, ghost=None, on_pose=None,
                 open_port=devports.open_port, retry=0.25, threads=1, no_frame_after=2.0, worker=True,
                 model="direct", ui_load=0.0, ui_load_gil=False):
        self.session = session
        self.bindings = bindings
        self.protocol = protocols.get(protocol)
        self.baud = baud or self.protocol.baud
        self.applier, self.ghost = applier, ghost
        self.on_pose = on_pose  # test hook: called with each applied Pose
        self.queue = queue.Queue()
        self.readers = []
        self._open_port, self._retry, self._no_frame_after = open_port, retry, no_frame_after
        self.fatal = None
        self.running = False
        self.take = None  # the closed take's dict, after stop() with a recorder
        self._timers = self._timer = None
        # One intra-op thread: batch-1 inference gains little from more, and spinning OpenMP
        # workers starve the reader threads on small machines. Restored at stop().
        self.threads, self._threads_before = threads, None
        self._switch_before = None
        self.use_worker, self.worker = worker, None
        self.model = model  # what the JSON names: a checkpoint path or "direct"
        self.main_ms = collections.deque(maxlen=100_000)  # s per pump (main-thread time)
        self.ui_load = ui_load  # s of simulated redraw after each headless pump (busy()), not in main_ms
        self.ui_load_gil = ui_load_gil  # that redraw holds the GIL (Python drawing) instead of releasing it

    # --- life cycle ---
    def open(self):
        """Opens every port here, on the calling thread, so a missing port or a permission
        problem is an error now; then starts one reader thread per port."""
        global _current
        if _current is not None and _current is not self and _current.running:
            raise DualPoseError("live mode is already running: stop it first")
        opened = []
        try:
            for path in self.bindings:
                opened.append(self._open_port(path, self.baud))
        except devports.DeviceError:
            for p in opened:
                p.close()
            raise
        self.readers = [PortReader(path, self.protocol, sensors, self.queue, self.baud, retry=self._retry,
                                   no_frame_after=self._no_frame_after, port=port,
                                   open_port=self._open_port).start()
                        for (path, sensors), port in zip(self.bindings.items(), opened, strict=True)]
        self.running = True
        _current = self
        if self.threads:
            import torch
            self._threads_before = torch.get_num_threads()
            torch.set_num_threads(self.threads)
        if self.use_worker:
            self.worker = InferenceWorker(self.session, self.queue, on_items=self._watch, threads=self.threads,
                                          prepare=self._prepare).start()
        # A reader parsing or the take writer encoding holds the GIL for up to the switch
        # interval (5 ms by default) before the main thread gets it back: keep that short.
        self._switch_before = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_S)
        return self

    def start(self, timers, interval=POLL_S):
        """Open the ports and drive the armature from a timer callback: ``timers`` is
        bpy.app.timers in Blender (anything with register/unregister/is_registered)."""
        self.open()
        self._interval = interval
        self._timers, self._timer = timers, self._tick
        timers.register(self._timer, first_interval=0.0)
        return self

    def stop(self):
        """Stops the timer and the readers; returns the session summary. Safe to call twice."""
        global _current, _last
        if self._timer is not None:
            if self._timers.is_registered(self._timer):
                self._timers.unregister(self._timer)
            self._timer = None
        if self.worker is not None:
            self.worker.stop()  # a round in flight (an inference) finishes first
        for r in self.readers:
            r.stop()
        self.readers = []
        self.running = False
        if self._threads_before is not None:
            import torch
            torch.set_num_threads(self._threads_before)
            self._threads_before = None
        if self._switch_before is not None:
            sys.setswitchinterval(self._switch_before)
            self._switch_before = None
        if _current is self:
            _current = None
        _last = self
        recorder, self.session.recorder = self.session.recorder, None
        if recorder is not None:
            from .take import TakeNotSaved
            try:
                self.take = recorder.close()
            except TakeNotSaved as exc:   # the take is whole in memory and in its journal
                self.take = exc.take
                raise
        return self.summary()

    def summary(self):
        """The session's summary plus the loop's own figures: main_thread_ms and the model."""
        out = self.session.summary()
        out["main_thread_ms"] = ms_percentiles(self.main_ms)
        out["model"] = self.model
        return out

    def locked(self):
        """Hold this while changing the session from the main thread (calibrate, record):
        the worker steps it between two pumps."""
        return self.worker.session_lock if self.worker is not None else contextlib.nullcontext()

    def swap_recorder(self, recorder):
        """Sets the session's recorder; returns the previous one (None if none)."""
        with self.locked():
            old, self.session.recorder = self.session.recorder, recorder
        return old

    # --- the step ---
    def drain(self, wait=0.0):
        items = []
        try:
            items.append(self.queue.get(timeout=wait) if wait > 0 else self.queue.get_nowait())
            while True:
                items.append(self.queue.get_nowait())
        except queue.Empty:
            pass
        return items

    def pump(self, wait=0.0):
        """The one function both drivers call: with the worker, take its newest pose and apply
        it; without, drain, step and apply here. Returns the applied Pose or None."""
        if self.worker is not None:
            if wait > 0:
                self.worker.wait(wait)
            t0 = time.perf_counter()
            if self.worker.error is not None:
                raise self.worker.error
            pose = self.worker.take()
            if pose is not None:
                self._apply(pose, flush=False)
            self.main_ms.append(time.perf_counter() - t0)
            return pose
        items = self.drain(wait)
        t0 = time.perf_counter()
        self._watch(items)
        pose = self.session.step(time.monotonic(), items)
        if pose is not None:
            self._apply(pose)
        elif self.session.recorder is not None:
            self.session.recorder.maybe_flush(time.monotonic())
        self.main_ms.append(time.perf_counter() - t0)
        return pose

    def _prepare(self, pose):
        """On the worker: the appliers' pure-torch share of posing, so the timer only writes."""
        pose.prepared = (None if self.applier is None else self.applier.prepare(pose.local),
                         None if self.ghost is None or pose.ghost is None else self.ghost.prepare(pose.ghost[-1]))

    def _apply(self, pose, flush=True):
        prepared = pose.prepared or (None, None)
        if self.applier is not None:
            self.applier.apply(pose.local, prepared[0])
            driver = getattr(self.applier, "root_driver", None)   # root translation (issue 12)
            if driver is not None and getattr(pose, "root", None) is not None:
                driver.apply_live(pose.root)
        if self.ghost is not None and pose.ghost is not None:
            self.ghost.apply(pose.ghost[-1], prepared[1])
        self.session.applied(time.monotonic(), pose, flush=flush)
        if self.on_pose is not None:
            self.on_pose(pose)

    def _watch(self, items):
        """A fatal port event (a permission error, a port that never sent a frame) stops the loop."""
        for it in items:
            if isinstance(it, protocols.PortEvent) and it.kind in ("error", "no_frames") and self.fatal is None:
                if it.kind == "error" or not self._heard_from(it.sensors):
                    self.fatal = it.message

    def _heard_from(self, sensors):
        return any(self.session.stats.received[s] for s in sensors)

    def _tick(self):
        # Returning None ends a bpy timer; forget it first so stop() does not unregister it from
        # inside its own call.
        if not self.running:
            self._timer = None
            return None
        try:
            self.pump()
        except Exception:
            self._timer = None
            self.stop()  # never leave a timer that raises every 4 ms
            raise
        if self.fatal:
            self._timer = None
            self.stop()
            return None
        return self._interval

    def run_headless(self, seconds=None, stop_on_fatal=True, until=None):
        """Pumps the step for ``seconds`` (None: until KeyboardInterrupt); raises DualPoseError on a
        fatal port problem or failed calibration when ``stop_on_fatal``. until: an Event (a
        replayed take's end): once it is set, pump DRAIN_S more and stop, whatever ``seconds``."""
        try:
            if not self.running:
                self.open()
            end = None if seconds is None else time.monotonic() + seconds
            while end is None or time.monotonic() < end:
                if until is not None and until.is_set():
                    end = min(end or math.inf, time.monotonic() + DRAIN_S)
                    until = None
                self.pump(wait=POLL_S)
                if self.ui_load:
                    busy(self.ui_load, self.ui_load_gil)
                problem = self.fatal or self.session.failure  # headless, a failed calibration is fatal too
                if problem and stop_on_fatal:
                    raise DualPoseError(problem)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
        return self.summary()


_BLOCK = bytes(32768)


def busy(seconds, hold_gil=False):
    """A simulated viewport redraw: the main thread computes for ``seconds``. By default like
    Blender's own C drawing, which runs with the GIL released (hashing a buffer: CPU work that
    releases the GIL); ``hold_gil``: like Python draw code, a pure-Python spin (the worst case)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        if not hold_gil:
            hashlib.sha256(_BLOCK).digest()


def stop_current():
    """Stop the running loop, if any (add-on unregister, file load)."""
    loop = _current
    return loop.stop() if loop is not None else None
