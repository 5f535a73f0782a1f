"""``python -m services.supervisor``: supervise services started elsewhere (e.g. by docker-compose)."""

import argparse
import sys

from services.supervisor import main
from services.supervisor.cli import add_supervisor_arguments, config_from_args

parser = argparse.ArgumentParser(prog="python -m services.supervisor", description=__doc__)
add_supervisor_arguments(parser, embedded=False)
sys.exit(main(config_from_args(parser.parse_args(), embedded=False)))
