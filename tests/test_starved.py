"""Big maps: a POI the default controller starves, and the check that scales with the map.

The default NMPC's cost-to-go pulls towards one POI at a time, the one with the largest heat per
metre of path (sandbox/control/ocp.py, `travel_gains`). On a big map a POI far from the others
whose heat grows slowly (l_max = 10 m, 16-20 m from the patrolled POIs: the heating term peaks
at 8.8 m and fades beyond) scores below the patrolled POIs forever and is never visited, although
one visit lowers the time-averaged summed heat J (docs/safety.md, "Big maps: a POI that
starves": user-big-map-000, 900 s, J 3.397 without the visit, 3.220 with one forced visit at
90 s). `recon worlds fly`'s check judges visits only in runs at least as long as the world's
coverage time (`worldgen.coverage_time_s`, a tour from the start at the speed bound); these
tests fly three coverage times, the least that tells a starved POI from one visited late.
"""

from __future__ import annotations

import pytest

from sandbox import userworlds as uw
from sandbox import worldgen

#: flights of this many coverage times: a POI unvisited that long is starved, not late
TOURS = 3.0


@pytest.fixture(scope="module")
def big_maps(tmp_path_factory):
    """The two big maps where the default starved a POI: the user family's big-map-000 (29 m,
    6 POIs, P6 unvisited in 900 s) and the seeded big-map family's seed 1 (32 m, 8 POIs, P4 and
    P6 unvisited in 334 s)."""
    out = tmp_path_factory.mktemp("big")
    return [uw.user_world("big-map", 0, out / "user-000"), uw.big_map_world(1, out / "family-001")]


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
@pytest.mark.xfail(
    strict=True,
    reason="open defect (docs/safety.md, 'Big maps: a POI that starves'): the cost-to-go's target "
    "index xi / D never picks a slowly heating POI far from the patrol (user-big-map-000: P6 "
    "unvisited in 900 s although one visit lowers J by 5 %); the index variants tried raised J",
)
def test_no_reachable_poi_starves_on_big_maps(big_maps):
    """The default controller visits every reachable POI within three coverage times."""
    starved = []
    for sc in big_maps:
        row = worldgen.fly_world(sc, worldgen.FLY_CONTROLLERS[0], TOURS * worldgen.coverage_time_s(sc))
        assert row["ok"] and row["contact_steps"] == 0 and row["visits_judged"]
        if row["visited"] < row["reachable"]:
            starved.append((row["world"], f"{row['visited']}/{row['reachable']}", round(row["duration_s"])))
    assert not starved, f"POIs starved (world, visited, s flown): {starved}"
