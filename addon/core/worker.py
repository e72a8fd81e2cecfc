"""Inference off the main thread: one worker thread owns the session's compute.

The reader threads fill a queue; the worker drains it, runs ``LiveSession.step`` (ticks,
frames, the predictor: torch releases the GIL while it computes) and publishes the newest
finished Pose in a one-place slot, with what posing the rig needs computed (``prepare``: the
bones' basis rotations, pure torch). The main thread (a bpy timer in Blender) only ``take()``s
that pose and writes it, so it never waits for inference and never queues behind it:

- the slot holds one pose; a pose replaced before the main thread took it is *superseded*:
  dropped and counted (``late``), never shown late;
- a backlog of ticks in one round runs the network once, on the newest tick; the older ticks
  only enter the window (``session.step(newest_only=True)``) and are counted late too;
- the worker never touches bpy (tests check it), and the main thread takes the session lock
  only for the rare settings changes (calibrate, record), never per tick.

``process(items, now)`` is one round, callable from a test with an explicit clock; the
thread only calls it in a loop.
"""
import queue
import threading
import time


class InferenceWorker:
    def __init__(self, session, inbox, clock=time.monotonic, poll=0.002, on_items=None, threads=None,
                 prepare=None):
        self.session = session
        self.prepare = prepare  # called on the worker with each pose before it is published (no bpy)
        self.threads = threads  # torch intra-op threads on this thread (None: leave as is)
        self.inbox = inbox
        self.clock = clock
        self.poll = poll
        self.on_items = on_items  # called on the worker with each round's items (fatal port events)
        self.lock = threading.Lock()  # guards the slot only: held for microseconds
        self.session_lock = threading.RLock()  # held while a round steps the session
        self.ready = threading.Event()  # set when the slot holds a pose
        self._slot = None
        self.published = 0
        self.superseded = 0
        self.error = None  # an exception the worker died of (the main thread re-raises it)
        self._stop = threading.Event()
        self._thread = None
        self.probe = None  # a stage clock (addon/bench/tick.py) or None

    # --- the worker side ---
    def process(self, items=(), now=None):
        """One round: step the session with ``items`` at ``now``; publish its pose. Returns it."""
        with self.session_lock:
            pose = self.session.step(self.clock() if now is None else now, items, newest_only=True)
            recorder = self.session.recorder
            if recorder is not None:
                recorder.maybe_flush(self.clock() if now is None else now)
        if pose is not None:
            if self.prepare is not None:
                self.prepare(pose)
            self._publish(pose)
            if self.probe is not None:
                self.probe.mark("hand-off")
        return pose

    def _publish(self, pose):
        with self.lock:
            old, self._slot = self._slot, pose
            self.published += 1
            if old is not None:
                self.superseded += 1
                self.session.stats.late += 1  # its older backlog ticks were counted by the step
        self.ready.set()

    def _drain(self):
        items = []
        try:
            items.append(self.inbox.get(timeout=self.poll))
            while True:
                items.append(self.inbox.get_nowait())
        except queue.Empty:
            pass
        return items

    def _run(self):
        try:
            if self.threads:
                import torch
                torch.set_num_threads(self.threads)
            while not self._stop.is_set():
                items = self._drain()
                if self.on_items is not None and items:
                    self.on_items(items)
                self.process(items)
        except Exception as exc:  # the main thread reports it and stops the loop
            self.error = exc
            self.ready.set()

    # --- the main-thread side ---
    def take(self):
        """The newest finished pose, or None when nothing new arrived since the last take."""
        with self.lock:
            pose, self._slot = self._slot, None
            self.ready.clear()
        return pose

    def wait(self, timeout):
        """Block until a pose is ready (headless drivers; a bpy timer never waits)."""
        return self.ready.wait(timeout)

    def start(self):
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="dualpose-infer", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout=5.0):
        """Ends the thread after its current round (an inference in flight finishes first)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def alive(self):
        return self._thread is not None and self._thread.is_alive()
