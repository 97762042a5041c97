"""Config-driven calibration campaigns: validated YAML, a resumable SQLite run store, local or
Dask execution, and the per-step chain design -> runs -> fit -> inversion -> verification.

Example
-------
>>> from doe_straw.campaign import load_campaign, run_campaign, campaign_status
>>> c = load_campaign("examples/rice_straw_mock.yaml")          # doctest: +SKIP
>>> run_campaign(c)["parameters"]["straw-steel.restitution"]     # doctest: +SKIP
0.3619...

See ``docs/campaigns.md`` for the file format, the store layout and the failure policy.
"""

from .config import Campaign, CampaignConfigError, Problem, Step, load_campaign, parse_campaign
from .runner import EXTRA_BACKENDS, PLUGINS_ENV, RunSpec, execute_run
from .steps import StepFailed, campaign_status, run_campaign
from .store import Store

__all__ = [
    "Campaign",
    "CampaignConfigError",
    "Problem",
    "Step",
    "load_campaign",
    "parse_campaign",
    "run_campaign",
    "campaign_status",
    "StepFailed",
    "Store",
    "RunSpec",
    "execute_run",
    "EXTRA_BACKENDS",
    "PLUGINS_ENV",
]
