import sys

from marble.services.router import main, parse_args

config, if_taken = parse_args()
sys.exit(main(config, if_taken=if_taken))
