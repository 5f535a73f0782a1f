"""``marble send`` and ``marble echo``: commands in and messages out on the shell (``client`` does the bus work)."""
