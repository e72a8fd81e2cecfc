"""Stop signals for the CLI: SIGTERM (a service manager, `kill`) and SIGHUP (a closed terminal)
stop a command as Ctrl-C does, and inside `whole()` every stop waits for the block's end: a clip
is written whole, and Blender's operators, which print an exception raised inside them and carry
on, never see one."""
import contextlib
import signal
import threading

_pending = []
_depth = [0]


class Stopped(KeyboardInterrupt):
    """A stop by signal: its exit code is 128 + the signal's number (143 for SIGTERM), as a shell's."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum


def exit_code(exc):
    return getattr(exc, "exit_code", 128 + signal.SIGINT)


def _stop(signum, frame):
    if signum != signal.SIGINT:
        signal.signal(signum, signal.SIG_IGN)   # once: a second SIGTERM must not cut the save short
    if _depth[0]:
        _pending.append(signum)
        return
    raise Stopped(signum)


@contextlib.contextmanager
def stop_as_ctrl_c():
    """For one command: a recording keeps its take and its .blend, replay removes its links.
    Only where a signal was left at its default (not inside a Blender that handles it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {}
    for name, default in (("SIGTERM", signal.SIG_DFL), ("SIGHUP", signal.SIG_DFL),
                          ("SIGINT", signal.default_int_handler)):
        sig = getattr(signal, name, None)
        if sig is not None and signal.getsignal(sig) is default:
            saved[sig] = signal.signal(sig, _stop)
    _pending.clear()
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def whole():
    """A block a stop never cuts in two: a signal that arrives inside it stops the command at its end."""
    _depth[0] += 1
    try:
        yield
    finally:
        _depth[0] -= 1
    if not _depth[0] and _pending:
        raise Stopped(_pending.pop(0))
