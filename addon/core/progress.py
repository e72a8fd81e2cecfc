"""One progress reporter: Blender's progress bar in the UI, a line on the CLI."""
import sys
import time


class Progress:
    def __init__(self, label, total, window_manager=None, stream=None):
        self.label, self.total = label, max(int(total), 1)
        self.wm = window_manager
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self._last = 0.0
        if self.wm is not None:
            self.wm.progress_begin(0, self.total)

    def update(self, done, extra=""):
        self.done = done
        if self.wm is not None:
            self.wm.progress_update(done)
            return
        now = time.monotonic()
        if now - self._last < 0.25 and done < self.total:
            return
        self._last = now
        pct = 100.0 * done / self.total
        self.stream.write(f"\r{self.label}: {done}/{self.total} ({pct:5.1f}%) {extra}")
        self.stream.flush()

    def finish(self):
        if self.wm is not None:
            self.wm.progress_end()
        else:
            self.update(self.total)
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.finish()
