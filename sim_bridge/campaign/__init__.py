"""Monte Carlo campaigns: every controller over many perturbed flights, on Dask.

``groundstation campaign CAMPAIGN`` (:mod:`.cli`). A campaign file (:mod:`.spec`) names a
base mission, the controllers and references to compare, and distributions
(:mod:`.distributions`) over any of the mission's keys, separately for what the plant is,
what the controllers believe and where the flight goes. Every sample is reproducible
from the campaign's seed and its index alone, and every controller flies the same
sampled world. Each flight (:mod:`.flight`) is one offline
:func:`~sim_bridge.simulate.simulate` run and one row of ``results.parquet``
(:mod:`.store`); the flights run on a Dask cluster or in this process (:mod:`.engine`);
:mod:`.summary` writes ``summary.md`` and the figures.

Importing this package needs only what the ground station needs; running a campaign
needs the ``campaign`` extra (dask, distributed, pyarrow, rich).
"""

from sim_bridge.campaign.spec import (
    Campaign,
    CampaignError,
    DrawError,
    Parameter,
    builtin_campaigns,
    load_campaign,
)

__all__ = [
    "Campaign",
    "CampaignError",
    "DrawError",
    "Parameter",
    "builtin_campaigns",
    "load_campaign",
]
