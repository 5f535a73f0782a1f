import sys

from marble.services.router import main, parse_args

sys.exit(main(parse_args()))
