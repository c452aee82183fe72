"""Random per-POI gains: the heat law's k_inc, k_dec, k_sigma, l_max and the initial heats drawn
log-uniformly over four to six decades for every POI of the shipped worlds, flown by the default
controller. A user sets these in a scenario's [[pois]] tables; nothing bounds how hard they make
the NMPC pull. Whatever the gains, the safety layer is to keep the drone off the obstacles and the
verdict is to say what happened.

Found by this family (docs/safety.md, "Random POI gains"): on `obstacle`, two draws of 16 touch
the box (one with the safety layer's filter on while the NMPC's pitch carries the drone in, one
at a corner none of the four rays sees);
and on `wall` the planner failing between 20 recoveries read OK until the verdict's cascade
counted the planner's own steps across them. The first is an open defect (a strict xfail below).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from sandbox.control.registry import make_controller, scenario_settings
from sandbox.loop import run
from sandbox.scenario import load_scenario
from sandbox.verdict import verdict

SEEDS = range(16)
DURATION_S = 15.0
WORLDS = ("conglomerate", "distributed", "wall", "obstacle")
CONTROLLER = "comp-safe-nmpc"


def random_gains(seed: int):
    """A shipped world with each POI's gains redrawn: each gain kept (60 %) or drawn log-uniform
    (k_inc, k_dec 1e-3..1e3; k_sigma 1e-2..1e2; l_max 0.1..100 m; xi0 uniform in [0, 1])."""
    rng = np.random.default_rng(seed)
    scenario = load_scenario(str(rng.choice(WORLDS)))
    pois = []
    for poi in scenario.pois:
        draw = {
            "k_inc": 10 ** rng.uniform(-3, 3),
            "k_dec": 10 ** rng.uniform(-3, 3),
            "k_sigma": 10 ** rng.uniform(-2, 2),
            "l_max_m": 10 ** rng.uniform(-1, 2),
            "xi0": float(rng.uniform(0, 1)),
        }
        pois.append(dataclasses.replace(poi, **{k: float(v) for k, v in draw.items() if rng.random() < 0.6}))
    return dataclasses.replace(scenario, pois=tuple(pois))


@pytest.fixture(scope="module")
def flights():
    out = {}
    for seed in SEEDS:
        scenario = random_gains(seed)
        controller = make_controller(CONTROLLER, scenario_settings(scenario.controller, CONTROLLER))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the heat law's cosh may overflow at k_sigma 1e2: it must not raise
            data = run(scenario, controller, duration_s=DURATION_S, seed=seed)
        out[seed] = (scenario, data, verdict(data))
    return out


def test_the_draws_change_the_gains_by_decades():
    gains = np.array([[p.k_inc, p.k_dec, p.k_sigma, p.l_max_m] for s in SEEDS for p in random_gains(s).pois])
    assert len({random_gains(s).name for s in SEEDS}) >= 3  # most of the worlds are drawn
    assert (gains.max(axis=0) / gains.min(axis=0) > 1e2).all()  # each gain spans two decades or more


@pytest.mark.slow
def test_every_flight_is_finite_and_its_verdict_says_what_happened(flights):
    for seed, (_, data, v) in flights.items():
        assert np.isfinite(data.state).all() and np.isfinite(data.heat).all(), seed
        if data.contact.any():
            assert "contact" in v.codes, seed
        planner = data.shield_mode != 2  # the planner's own steps (the layer's recovery left out)
        fb = np.asarray(data.fallback, dtype=bool)[planner]
        longest = max((len(r) for r in "".join("1" if f else "0" for f in fb).split("0")), default=0)
        if longest >= 30:  # the horizon: the planner flew no plan for 1.5 s of its own steps
            assert "fallback-cascade" in v.codes, seed


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="open defect (docs/safety.md, 'Random POI gains'): with extreme gains on `obstacle` (seeds 10 "
    "and 15) the NMPC pitches into the box faster than the filter can level it (10), or flies at a corner "
    "the four rays do not see, its soft half-spaces outweighed by the heat (15)",
)
def test_no_draw_of_gains_flies_into_an_obstacle(flights):
    touched = {seed: scenario.name for seed, (scenario, data, _) in flights.items() if data.contact.any()}
    assert not touched, f"contact on {touched}"
