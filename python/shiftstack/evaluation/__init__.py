"""`shiftstack eval`: the paper's comparisons against today's denoisers, as a report.

`config` holds the suites, `methods` the denoisers compared under one sample budget,
`runner` renders (with caching) and measures, `report` writes index.html, results.json and
results.md.
"""

from .config import EvalConfig, load_config
from .runner import run_eval

__all__ = ["EvalConfig", "load_config", "run_eval"]
