"""Blender's own chatter kept out of stdout: BVH import ("parsing bvh", "zero length node
found"), saves, renders. Caught at the file-descriptor level (C code prints to fd 1 directly)
and, for Python code outside DualPose, at sys.stdout; shown on stderr with --verbose. DualPose's
own lines (a table, port paths, the --json summary) still reach stdout; stderr (errors,
progress) is never touched."""
import contextlib
import ctypes
import os
import sys
import tempfile

_OURS = __package__.rsplit(".", 2)[0]   # dualpose, or bl_ext.<repo>.dualpose


def _flush_c_stdio():
    """C's stdout buffer goes to the fd it was written for (before that fd changes)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)


class _Router:
    """sys.stdout while a command runs: lines printed from DualPose's modules go to ``ours``,
    everything else (Blender's Python add-ons: the BVH importer) to ``theirs``."""

    def __init__(self, ours, theirs):
        self.ours, self.theirs = ours, theirs

    def _target(self):
        frame = sys._getframe(2)   # write() <- print() <- the caller
        name = frame.f_globals.get("__name__", "") if frame else ""
        return self.ours if name == _OURS or name.startswith(_OURS + ".") else self.theirs

    def write(self, text):
        return self._target().write(text)

    def flush(self):
        self.ours.flush()
        self.theirs.flush()

    def __getattr__(self, name):   # encoding, isatty, fileno...: the real stdout's
        return getattr(self.ours, name)


@contextlib.contextmanager
def caught(verbose=False):
    """Run a command with Blender's stdout chatter caught; with verbose, it is copied to stderr."""
    sys.stdout.flush()
    _flush_c_stdio()
    try:
        real_fd = os.dup(1)
    except OSError:   # no stdout at all: nothing to keep clean
        yield
        return
    log = tempfile.TemporaryFile()
    previous = sys.stdout
    try:
        writes_fd1 = previous.fileno() == 1
    except (AttributeError, OSError, ValueError):
        writes_fd1 = False   # pytest's capsys, or another in-process stream: leave it as it is
    ours = os.fdopen(os.dup(real_fd), "w", buffering=1, encoding=getattr(previous, "encoding", None) or "utf-8",
                     errors="replace") if writes_fd1 else previous
    theirs = open(log.fileno(), "w", encoding="utf-8", errors="replace", closefd=False)
    os.dup2(log.fileno(), 1)
    sys.stdout = _Router(ours, theirs)
    try:
        yield
    finally:
        with contextlib.suppress(Exception):
            theirs.flush()
            ours.flush()
        _flush_c_stdio()
        os.dup2(real_fd, 1)
        os.close(real_fd)
        sys.stdout = previous
        if ours is not previous:
            ours.close()
        theirs.close()
        if verbose:
            log.seek(0)
            sys.stderr.write(log.read().decode("utf-8", errors="replace"))
            sys.stderr.flush()
        log.close()
