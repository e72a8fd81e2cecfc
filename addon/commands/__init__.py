"""One module per `dualpose` subcommand; each has add_parser(sub) and sets `run`."""
from . import bake, bench, demo, info, live, package, replay, synth, table, train

MODULES = (info, package, synth, train, table, live, replay, bake, demo, bench)
