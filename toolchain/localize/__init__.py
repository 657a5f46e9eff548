"""`localize`: the attack characterization table derived from Monte Carlo runs of every scenario
through the calibrated detectors, and how well the IDS detects and localizes with it.

montecarlo.py runs and observes; table.py derives the table, judges held-out runs with it, and
sets it beside the paper's Table II; campaign.py assembles the artifact and its Markdown/CSV.
The names below are loaded from campaign.py on first use (PEP 562), so that the IDS's runtime,
which reads the table (table.py), does not load the simulators with it.
"""

from __future__ import annotations

from ..lazy import lazy_names

__all__ = ["LocalizeOptions", "localize", "to_csv", "to_json_bytes", "to_markdown"]
__getattr__ = lazy_names(__name__, dict.fromkeys(__all__, "campaign") | {"LocalizeOptions": "montecarlo"})
