"""Campaign files, samples and summaries (no flight runs on Dask here: test_campaign_run.py)."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from groundstation.missions import load_mission
from sim_bridge.campaign import CampaignError, DrawError, builtin_campaigns, load_campaign
from sim_bridge.campaign.flight import fly
from sim_bridge.campaign.spec import Campaign, parse_key
from sim_bridge.campaign.summary import eta_squared, percentile, summarise, t_interval, wilson
from sim_bridge.plant import world_config

HEAD = """
[campaign]
mission = "indoor"
controllers = ["adaptive", "pid"]
samples = 4
seed = 7
duration_s = 1.0
"""


def campaign(body: str = "", head: str = HEAD, name: str = "test.toml") -> Campaign:
    return Campaign.from_text(textwrap.dedent(head) + textwrap.dedent(body), name)


def error(body: str, head: str = HEAD) -> str:
    with pytest.raises(CampaignError) as exc:
        campaign(body, head)
    return str(exc.value)


# -- reading ---------------------------------------------------------------------------------
def test_the_shipped_robustness_campaign_loads_and_varies_every_kind_of_parameter():
    assert "robustness" in builtin_campaigns()
    c = load_campaign("robustness")
    assert c.controllers == ("adaptive", "pid", "antiswing") and c.base.name == "indoor"
    tables = {p.path[0] for p in c.parameters}
    assert {"world", "sensors", "system", "start", "target"} <= tables
    kinds = {p.dist.kind for p in c.parameters}
    assert {"uniform", "normal", "lognormal"} <= kinds


def test_keys_nested_tables_and_indices_read_the_same():
    c = campaign(
        """
        [plant.world.cargo]
        mass = { dist = "uniform", low = 0.4, high = 0.5 }
        [plant]
        "world.vehicles[1].mass" = 1.7
        [scenario]
        "start.xi1[2]" = { dist = "normal", mean = 1.54, std = 0.01, bounds = [1.5, 1.6] }
        """
    )
    names = [p.name for p in c.parameters]
    assert names == [
        "plant.world.cargo.mass",
        "plant.world.vehicles[1].mass",
        "scenario.start.xi1[2]",
    ]
    assert parse_key("world.vehicles[1].mass") == ("world", "vehicles", 1, "mass")
    m = c.mission(c.draw(7, 0))
    assert world_config(m).vehicles[1].mass == 1.7
    assert 1.5 <= m.start.xi1[2] <= 1.6


@pytest.mark.parametrize(
    ("body", "wanted"),
    [
        ('[plant]\n"world.cargo.mas" = 0.4', r"plant\.world\.cargo\.mas.*did you mean 'mass'"),
        (
            '[plant]\n"system.mo" = 0.4',
            r"plant\.system\.mo.*what the controllers believe.*\[belief\]",
        ),
        ('[belief]\n"world.cargo.mass" = 0.4', r"belief\.world\.cargo\.mass.*\[plant\]"),
        ('[belief]\n"sytem.mo" = 0.4', r"belief\.sytem\.mo.*did you mean 'system'"),
        ('[plant]\n"sensors.seed" = 3', r"plant\.sensors\.seed: cannot vary"),
        (
            '[plant]\n"world.cargo.mass" = { low = 0.3, high = 0.5 }',
            r"plant\.world\.cargo\.mass\.dist: missing",
        ),
        (
            '[plant]\n"world.cargo.mass" = { dist = "gauss", mean = 0.4 }',
            r"dist: must be one of .*normal",
        ),
        (
            '[plant]\n"world.cargo.mass" = { dist = "uniform", low = 0.5, high = 0.3 }',
            r"plant\.world\.cargo\.mass\.high: must be above low",
        ),
        (
            '[plant]\n"world.cargo.mass" = { dist = "normal", mean = 0.43, std = 0.2 }',
            r"plant\.world\.cargo\.mass: normal\(0\.43, 0\.2\) can draw -0\.77.*"
            r"world\.cargo\.mass: must be positive",
        ),
        (
            '[belief]\n"system.mo" = { dist = "uniform", low = 0.3, high = 60.0 }',
            r"belief\.system\.mo: uniform\(0\.3, 60\) can draw 60.*system\.mo.*outside",
        ),
        (
            '[plant]\n"world.wind.mean" = { dist = "normal", mean = [0, 0], std = [1, 1, 1] }',
            r"plant\.world\.wind\.mean: lists of different lengths",
        ),
        (
            '[plant]\n"world.wind.mean" = { dist = "uniform", low = 0, high = 1 }',
            r"world\.wind\.mean: must be a list of 3",
        ),
        (
            '[plant]\n"world.vehicles[2].mass" = 1.7',
            r"plant\.world\.vehicles\[2\]\.mass: world\.vehicles has 2 entries",
        ),
        ('[plant]\n"world.cargo..mass" = 1.0', r"not a dotted key"),
        (
            '[scenario]\n"start.xi1" = 1.0\n"start.xi1[0]" = 1.0',
            r"start\.xi1 and start\.xi1\[0\] overlap",
        ),
        (
            '[plant]\n"sensors.latency_s" = '
            '{ dist = "choice", values = [0.0, 0.01], weights = [1] }',
            r"weights: must be a list of 2",
        ),
    ],
)
def test_a_bad_parameter_is_an_error_naming_its_key(body, wanted):
    import re

    message = error(body)
    assert re.search(wanted, message), message


@pytest.mark.parametrize(
    ("head", "wanted"),
    [
        ("[campaign]\ncontrollers = ['pid']\n", r"campaign\.mission: missing"),
        ("[campaign]\nmission = 'nowhere.toml'\n", r"campaign\.mission: no such mission file"),
        (
            "[campaign]\nmission = 'indoor'\ncontrollers = ['pdi']\n",
            r"controllers\[0\]: unknown controller 'pdi'.*'pid'",
        ),
        (
            "[campaign]\nmission = 'indoor'\nreferences = ['smoth']\n",
            r"references\[0\].*did you mean 'smooth'",
        ),
        ("[campaign]\nmission = 'indoor'\nsamples = 0\n", r"campaign\.samples: 0 is outside"),
        (
            "[campaign]\nmission = 'indoor'\nseeds = 3\n",
            r"campaign\.seeds: unknown key \(did you mean 'seed'\?\)",
        ),
        (
            "[campaign]\nmission = 'indoor'\n[plnt]\n",
            r"plnt: unknown key \(did you mean 'plant'\?\)",
        ),
        ("[campaign\n", r"not valid TOML"),
        ("", r"campaign: missing table"),
    ],
)
def test_a_bad_campaign_table_is_an_error_naming_its_key(head, wanted):
    import re

    assert re.search(wanted, error("", head)), error("", head)


def test_a_mission_path_is_relative_to_the_campaign_file(tmp_path):
    (tmp_path / "m.toml").write_text(load_mission("outdoor").source_text)
    (tmp_path / "c.toml").write_text("[campaign]\nmission = 'm.toml'\n")
    c = load_campaign(tmp_path / "c.toml")
    assert c.base.name == "outdoor" and c.mission_source == str(tmp_path / "m.toml")
    with pytest.raises(CampaignError, match="no such campaign file"):
        load_campaign(tmp_path / "absent.toml")


# -- samples ---------------------------------------------------------------------------------
BODY = """
[plant]
"world.cargo.mass" = { dist = "uniform", low = 0.35, high = 0.52 }
"world.wind.mean" = { dist = "normal", mean = 0.0, std = [0.3, 0.3, 0.05], bounds = [-0.5, 0.5] }
"sensors.latency_s" = { dist = "lognormal", median = 0.01, sigma = 0.5, bounds = [0.0, 0.03] }
[belief]
"system.mo" = { dist = "normal", mean = 0.43, std = 0.01 }
[scenario]
"start.theta_s_deg" = { dist = "choice", values = [-4.0, 0.0, 4.0], weights = [1, 0, 1] }
"""


def test_a_sample_depends_only_on_the_seed_and_its_index():
    c = campaign(BODY)
    first = [c.draw(7, i) for i in range(20)]
    assert c.draw(7, 13) == first[13]  # whatever was drawn before
    assert c.draw(8, 13) != first[13] and c.draw(7, 12) != first[13]
    again = campaign(BODY)  # the same file read again
    assert [again.draw(7, i) for i in range(20)] == first
    # adding a parameter leaves the others' draws as they were
    more = campaign(BODY + '"target.xi1[0]" = { dist = "uniform", low = 0.9, high = 1.1 }\n')
    extra = more.draw(7, 13)
    assert {k: v for k, v in extra.items() if k in first[13]} == first[13]
    assert Campaign.flight_seed(7, 13) == Campaign.flight_seed(7, 13) != Campaign.flight_seed(7, 14)


def test_draws_follow_their_distributions_within_their_bounds():
    c = campaign(BODY)
    draws = [c.draw(1, i) for i in range(400)]
    mass = np.array([d["plant.world.cargo.mass"] for d in draws])
    wind = np.array([d["plant.world.wind.mean"] for d in draws])
    latency = np.array([d["plant.sensors.latency_s"] for d in draws])
    swing = [d["scenario.start.theta_s_deg"] for d in draws]
    assert mass.min() >= 0.35 and mass.max() <= 0.52 and abs(mass.mean() - 0.435) < 0.01
    assert np.abs(wind).max() <= 0.5 and abs(wind[:, 0].std() - 0.26) < 0.04  # truncated 0.3
    assert latency.max() <= 0.03 and abs(np.median(latency) - 0.01) < 0.0015
    assert set(swing) == {-4.0, 4.0}  # weight 0 is never drawn


def test_plant_and_belief_are_drawn_separately():
    c = campaign(BODY)
    values = c.draw(7, 3)
    m = c.mission(values)
    # what the controllers believe changed, the plant did not follow it (and vice versa)
    assert m.system.mo == values["belief.system.mo"] != 0.43
    assert world_config(m).cargo.mass == values["plant.world.cargo.mass"]
    assert world_config(m).cables[0].length == 1.68  # the base's, spelled out in the plant


def test_every_controller_flies_the_same_sampled_world():
    c = campaign(BODY)
    a, b = fly(c, 7, 2, "adaptive", None), fly(c, 7, 2, "pid", None)
    params = [k for k in a if k.startswith(("plant.", "belief.", "scenario."))]
    assert params and all(a[k] == b[k] for k in params)
    assert a["flight_seed"] == b["flight_seed"] and a["sample"] == b["sample"] == 2
    assert a["theta_max_deg"] != b["theta_max_deg"]  # two controllers, one world
    assert a["outcome"] == b["outcome"] == "completed"


def test_an_unreachable_formation_is_the_samples_outcome_not_an_error():
    c = campaign(
        """
        [scenario]
        "target.xi2" = { dist = "choice", values = [[1.4, 0.6, 1.8], [1.4, 4.6, 1.8]] }
        [plant]
        "world.cables[0].length" = { dist = "choice", values = [1.68, 0.5] }
        "world.cables[1].length" = { dist = "choice", values = [1.71, 0.5] }
        """
    )
    rows = [fly(c, 7, i, "pid", None) for i in range(12)]
    outcomes = {r["outcome"] for r in rows}
    assert "unreachable" in outcomes and "completed" in outcomes and "error" not in outcomes
    bad = [r for r in rows if r["outcome"] == "unreachable"]
    assert all(r["theta_max_deg"] is None and r["cause"] for r in bad)
    assert any("formation target" in r["cause"] for r in bad)  # the controllers' model
    assert any("the plant" in r["cause"] for r in bad)  # the plant's own cables
    with pytest.raises(DrawError) as exc:
        c.mission(
            {
                "scenario.target.xi2": [1.4, 4.6, 1.8],
                "plant.world.cables[0].length": 1.68,
                "plant.world.cables[1].length": 1.71,
            }
        )
    assert exc.value.status == "unreachable"


# -- the summary -----------------------------------------------------------------------------
def test_statistics_of_the_summary():
    x = np.array([3.0, 1.0, 2.0, math.inf, 4.0])
    assert percentile(x, 50) == 3.0 and percentile(x, 99) == math.inf
    assert math.isnan(percentile(np.array([math.nan]), 50))
    lo, hi = wilson(0, 20)
    assert lo == 0.0 and 0.1 < hi < 0.2
    mean, lo, hi = t_interval(np.array([1.0, 2.0, 3.0, 4.0]))
    assert mean == 2.5 and lo == pytest.approx(2.5 - 3.182446 * 1.290994 / 2, rel=1e-5)
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, 500)
    y = 3 * p + 0.1 * rng.standard_normal(500)
    assert eta_squared(list(p), y) > 0.9
    assert eta_squared(list(rng.uniform(0, 1, 500)), y) < 0.1


def test_the_summary_pairs_samples_and_counts_failures():
    c = campaign(BODY)

    def row(i, ctrl, theta, outcome="completed"):
        return {
            "sample": i,
            "controller": ctrl,
            "reference": "step",
            "outcome": outcome,
            "theta_max_deg": theta,
            "plant.world.cargo.mass": 0.4 + 0.01 * i,
        }

    rows = [row(i, "adaptive", 10.0 + i) for i in range(6)]
    rows += [row(i, "pid", 12.0 + 2 * i) for i in range(5)] + [row(5, "pid", None, "crash")]
    text = summarise(rows, c, samples=6, seed=7).markdown()
    assert "| adaptive | 6 | 6 | 0.0 %" in text and "| pid | 6 | 5 | 16.7 %" in text
    assert "crash 1" in text
    # paired: 5 samples where both completed, adaptive - pid = -2 - i, mean -4
    line = next(
        x for x in text.splitlines() if x.startswith("| max \\|θs\\|") and "adaptive - pid" in x
    )
    assert "| 5 | -4 (" in line and "| 100 % |" in line
    assert "`plant.world.cargo.mass`" in text
