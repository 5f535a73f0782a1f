"""Soak runs: the figures gathered while the whole system runs (``figures``), the thresholds and the verdict
(``verdict``), the report, its summary and the plot (``report``).

Bookkeeping over decoded messages and process samples only: no bus, no processes, no clock (``marble.tools.soak.run``
feeds it). Times are seconds of wall clock since the soak started (``wall_s``).

The plant's ``DeadlineReport`` counts are cumulative since *that plant process* started: a restarted plant starts
again from zero, so the counts are summed over plant incarnations. Memory growth per hour is the slope of a
least-squares line through the RSS samples of one process (after a warm-up), not end minus start, which would read
a single late allocation as a leak; it is judged over long fits only, and end minus start is a separate, coarse
limit that holds at any run length.
"""

from marble.tools.soak.data import (
    AXES,
    MB,
    DeadlineRow,
    DeadlineSeries,
    HealthBook,
    Observer,
    ResourceLog,
    SoakData,
    linear_growth,
    nearest_rank,
    service_name,
)
from marble.tools.soak.report import build_report, plot, summary_text
from marble.tools.soak.verdict import Check, Thresholds, checks_json, evaluate, verdict_text

__all__ = [
    "AXES", "MB", "Check", "DeadlineRow", "DeadlineSeries", "HealthBook", "Observer", "ResourceLog", "SoakData",
    "Thresholds", "build_report", "checks_json", "evaluate", "linear_growth", "nearest_rank", "plot", "service_name",
    "summary_text", "verdict_text",
]
