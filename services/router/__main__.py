import sys

from services.router import main, parse_args

sys.exit(main(parse_args()))
