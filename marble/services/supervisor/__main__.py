"""``python -m marble.services.supervisor``: supervise services started elsewhere (e.g. by docker-compose)."""

import argparse
import sys

from marble.services.supervisor import main
from marble.services.supervisor.cli import add_supervisor_arguments, config_from_args

parser = argparse.ArgumentParser(prog="python -m marble.services.supervisor", description=__doc__)
add_supervisor_arguments(parser, embedded=False)
sys.exit(main(config_from_args(parser.parse_args(), embedded=False)))
