"""The `dualpose` command: one argparse tree, used by the venv entry point and
by `blender -b --command dualpose`.

Exit codes: 0 success, 1 runtime error (one line on stderr), 2 usage error.
With --json the summary is the last line of stdout.

The command modules import neither bpy nor torch at the top: the venv's entry parses the
arguments (and answers --help and usage errors) before Blender or torch loads.
"""
import argparse
import json
import os
import sys

from . import bake, bench, chatter, demo, info, live, outputs, package, replay, signals, synth, table, train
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
        outputs.check_names(args)   # names the file system can hold, before it is asked about them
        check_outputs(args)   # no command writes over one of its inputs
    except UsageError as exc:
        print(exc.line(), file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    return args


def run(args):
    """Run parsed arguments; the exit code (0, or 1 after one line on stderr; 130/143 when stopped)."""
    try:
        outputs.check(args)   # every output's place and what it would replace, before any work
        with chatter.caught(getattr(args, "verbose", False)), signals.stop_as_ctrl_c():
            summary = args.run(args)
    except KeyboardInterrupt as exc:   # exit 130 after Ctrl-C, 143 after SIGTERM, as a shell's
        note = getattr(exc, "note", "")
        print(f"{PROG} {args.command}: interrupted" + (f": {note}" if note else ""), file=sys.stderr)
        return signals.exit_code(exc)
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
