"""``marble doctor``: what this machine can hold, measured in a few seconds before a run.

Two floors, each at the candidate rates: the **cyclic floor** (a real-time thread that only wakes at every tick;
ticks it wakes more than a period late are deadlines no loop could meet) and the **loop's shape** (one ping
answered by three pong processes over marble's own bus, paced at the rate, as the plant and its three axes are
with no work in them; round trips longer than a period are misses of a loop that does nothing). ``probe`` holds
the measurements, ``verdict`` the judgement (pure), ``command`` the CLI.
"""
