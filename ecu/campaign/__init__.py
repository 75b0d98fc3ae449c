"""Simulation campaigns: many `ecu simulate` runs over axes of options and config keys.

* :mod:`ecu.campaign.spec` - the TOML spec, resolved to one full config per run, keyed by its
  hash;
* :mod:`ecu.campaign.run` - ``run(config) -> result``, pure given its config and seed, the one
  function every executor calls;
* :mod:`ecu.campaign.engine` - executors (this process, a local Dask cluster, a remote Dask
  scheduler), the results store with resume, the progress bar and the results table;
* :mod:`ecu.campaign.report` - pivots over seeds, plots and the best gain set per hitch
  (`ecu analyze DIR`).
"""

from ecu.campaign.engine import CampaignReport, run_campaign
from ecu.campaign.spec import CampaignSpec, RunSpec, builtin_spec, load_spec, parse_spec

__all__ = ["CampaignReport", "CampaignSpec", "RunSpec", "builtin_spec", "load_spec",
           "parse_spec", "run_campaign"]
