"""The `dualpose` command: one argparse tree, used by the venv entry point and
by `blender -b --command dualpose`.

Exit codes: 0 success, 1 runtime error (one line on stderr), 2 usage error.
With --json the summary is the last line of stdout.

The command modules import neither bpy nor torch at the top: the venv's entry parses the
arguments (and answers --help and usage errors) before Blender or torch loads.
"""
import argparse
import contextlib
import json
import os
import signal
import sys
import threading

from . import bake, bench, chatter, demo, info, live, package, replay, synth, table, train
from .common import UsageError, check_outputs, strict_json

PROG = "dualpose"
# One module per subcommand; each has add_parser(sub) and sets `run` (and may set `check`:
# the usage rules argparse cannot say, such as one flag needing another).
COMMANDS = (info, package, synth, train, table, live, replay, bake, demo, bench)


class _Parser(argparse.ArgumentParser):
    def error(self, message):   # one line: the problem, and where the usage is
        raise UsageError(message, self.prog)


def build_parser():
    parser = _Parser(prog=PROG, description="DualPose: animate avatars from six IMUs.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module in COMMANDS:
        module.add_parser(sub)
    for command in sub.choices.values():
        command.add_argument("--verbose", action="store_true",
                             help="show Blender's own output (the BVH importer's, saves, renders) on stderr")
    return parser


def parse(argv):
    """The parsed arguments, or an exit code: 0 after --help, 2 after a usage error (printed)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help(sys.stderr)
            return 2
        check = getattr(args, "check", None)
        if check is not None:
            check(args)
        check_outputs(args)   # no command writes over one of its inputs
    except UsageError as exc:
        print(exc.line(), file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    return args


@contextlib.contextmanager
def _stop_signals_as_ctrl_c():
    """SIGTERM (a service manager, `kill`, a closed terminal's SIGHUP) stops a command as Ctrl-C
    does: a recording keeps its take and its .blend, replay removes its links. Only where the
    signal was left at its default (not inside a Blender that handles it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        signal.signal(signum, signal.SIG_IGN)   # once: a second SIGTERM must not cut the save short
        raise KeyboardInterrupt(signal.Signals(signum).name)

    saved = {}
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None and signal.getsignal(sig) is signal.SIG_DFL:
            saved[sig] = signal.signal(sig, interrupt)
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def run(args):
    """Run parsed arguments; the exit code (0, or 1 after one line on stderr)."""
    try:
        with chatter.caught(getattr(args, "verbose", False)), _stop_signals_as_ctrl_c():
            summary = args.run(args)
    except KeyboardInterrupt:
        print(f"{PROG} {args.command}: interrupted", file=sys.stderr)
        return 1
    except UsageError as exc:   # a usage rule only the run could check
        print(exc.line(), file=sys.stderr)
        return 2
    except Exception as exc:  # one clear line, the traceback only on request
        if os.environ.get("DUALPOSE_DEBUG"):
            raise
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 1
    if getattr(args, "json", False):   # strict JSON: NaN and infinities are written as null
        print(json.dumps(strict_json(summary), default=str, allow_nan=False))
    return 0


def main(argv=None):
    args = parse(list(sys.argv[1:] if argv is None else argv))
    return args if isinstance(args, int) else run(args)
