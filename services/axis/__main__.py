"""``python -m services.axis --axis N``: one axis worker."""

import argparse
import sys

from marble.runtime.service import add_common_arguments, common_config_from_args
from services.axis import AxisConfig, main

parser = argparse.ArgumentParser(prog="python -m services.axis", description=__doc__)
parser.add_argument("--axis", type=int, choices=(0, 1, 2), required=True, help="joint index")
add_common_arguments(parser, realtime=True)
args = parser.parse_args()
sys.exit(main(AxisConfig(axis=args.axis, common=common_config_from_args(args))))
