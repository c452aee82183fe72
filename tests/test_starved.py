"""Big maps: a POI the default controller starves, and the check that scales with the map.

The default NMPC's cost-to-go pulls towards one POI at a time, the one with the largest heat per
metre of path (sandbox/control/ocp.py, `travel_gains`). On a big map a POI far from the others
whose heat grows slowly (l_max = 10 m, 16-20 m from the patrolled POIs: the heating term peaks
at 8.8 m and fades beyond) scores below the patrolled POIs forever and is never visited, although
one visit lowers the time-averaged summed heat J (docs/safety.md, "Big maps: a POI that
starves": user-big-map-000, 900 s, J 3.397 without the visit, 3.220 with one forced visit at
90 s). `recon worlds fly`'s check judges visits only in runs at least as long as the world's
coverage time (`worldgen.coverage_time_s`, a tour from the start at the speed bound); these
tests fly three coverage times, the least that tells a starved POI from one visited late. Not
every unvisited POI is this defect: on two worlds of the seeded big-map family a forced visit
raised J (the same page).
"""

from __future__ import annotations

import pytest

from sandbox import userworlds as uw
from sandbox import worldgen

#: flights of this many coverage times: a POI unvisited that long is starved, not late
TOURS = 3.0


@pytest.fixture(scope="module")
def big_map_row(tmp_path_factory):
    """The default controller flown three coverage times (328 s) on the user family's
    big-map-000 (29 m, 6 POIs), where it starves P6 although one visit lowers J. (The seeded
    big-map family's seeds 1 and 4 leave POIs unvisited too, but there one forced visit raised J
    by 11 %: skipping them is the J-lower patrol, not this defect; docs/safety.md.)"""
    sc = uw.user_world("big-map", 0, tmp_path_factory.mktemp("big") / "user-000")
    return worldgen.fly_world(sc, worldgen.FLY_CONTROLLERS[0], TOURS * worldgen.coverage_time_s(sc))


@pytest.mark.slow
def test_the_visit_check_judges_a_starving_run_and_not_one_too_short_to_tell(tmp_path):
    """The hover LQR holds the start: every POI off the start starves. Flown three coverage times
    it is judged and counted unvisited; flown for half a coverage time it is counted apart, not
    judged, and the targets are not met either way."""
    sc = uw.big_map_world(4, tmp_path / "small", side_m=15.0, n_pois=3)
    coverage = worldgen.coverage_time_s(sc)
    assert 10.0 < coverage < 60.0
    for duration, judged in ((TOURS * coverage, True), (0.5 * coverage, False)):
        row = worldgen.fly_world(sc, "hover", duration)
        assert row["visits_judged"] is judged and row["coverage_s"] == pytest.approx(coverage)
        assert row["visited"] < row["reachable"] == 3
        s = worldgen.fly_summary([row], judged="hover")
        assert (s["unvisited_worlds"], s["unvisited_unjudged"]) == ((1, 0) if judged else (0, 1))
        assert not s["targets_met"]


@pytest.mark.slow
def test_the_big_map_is_flown_safely_and_long_enough_to_judge(big_map_row):
    r = big_map_row
    assert r["ok"] and r["contact_steps"] == 0 and r["parks"] == 0
    assert r["visits_judged"] and r["duration_s"] >= TOURS * r["coverage_s"] - 0.05
    assert r["reachable"] == 6


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="open defect (docs/safety.md, 'Big maps: a POI that starves'): the cost-to-go's target "
    "index xi / D never picks a slowly heating POI far from the patrol (user-big-map-000: P6 "
    "unvisited in 900 s although one visit lowers J by 5 %); the index variants tried raised J",
)
def test_no_reachable_poi_starves_on_a_big_map(big_map_row):
    """The default controller visits every reachable POI of big-map-000 within three coverage
    times (P6 is the one whose visit lowers J)."""
    r = big_map_row
    assert r["visited"] == r["reachable"], (
        f"{r['world']}: {r['visited']}/{r['reachable']} visited in {r['duration_s']:.0f} s"
    )
