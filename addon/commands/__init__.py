"""One module per `dualpose` subcommand; each has add_parser(sub) and sets `run`."""
from . import info, package, synth, train

MODULES = (info, package, synth, train)
