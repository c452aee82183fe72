"""The paper's claims on the PyBullet plant with the default NMPC: `recon reproduce` of the five
scenarios (and the obstacle's POIs without the box), each for its own duration (conglomerate and
obstacle 120 s, the others 60 s).

Slow: the five closed-loop runs are the longest module of the suite (the suite's measured time
is in CONTRIBUTING.md, "Tests"; the runs' solve times in docs/speed.md). Each
claim of sandbox/claims.py is one test; a claim this reproduction does not meet is marked
xfail(strict=True) with the measured figure, so that it is reported, never silently dropped, and
turns into a failure the day it starts to hold.
"""

import pytest

from sandbox.reproduce import SCENARIOS, reproduce

pytestmark = pytest.mark.slow

#: (scenario, words of the check) for every row of the paper's table and the beyond-the-paper one
CLAIMS = [
    ("conglomerate", "visited at least 2 times"),
    ("conglomerate", "first reached within 100-130 s"),
    ("conglomerate", "heat when the drone leaves the basin"),
    ("conglomerate", "turns down at P2"),
    ("conglomerate", "every POI is visited within 120 s"),
    ("distributed", "comes before 45 s"),
    ("distributed", "no heat reaches xi_max"),
    ("wall", "on the drone's side of the wall"),
    ("wall", "stays on its side"),
    ("wall", "grows from 30 s"),
    ("obstacle", "no contact and every POI visited"),
    ("obstacle", "later than with the same POIs and no box"),
    ("obstacle", "is minimised, not growing"),
    ("arena", "stays in the 3 x 5 m map"),
    ("arena", "acceleration's energy above 2 Hz"),
    ("arena", "visited at least as often"),
] + [
    (name, words)
    for name in SCENARIOS + ("obstacle-free",)
    for words in ("bound of Section IV", "never fails", "run verdict OK")
]

#: Claims this reproduction does not meet: (scenario, words) -> what was measured (2026-12-15,
#: the default controller, comp-safe-nmpc with the cost-to-go; docs/paper-behaviour.md explains
#: why). xfail(strict=True): reported, never silently dropped, and a failure the day one starts
#: to hold.
NOT_MET: dict[tuple[str, str], str] = {
    ("conglomerate", "visited at least 2 times"): "1 round before P2 (P1 2x, P3 1x, P5 2x)",
    ("conglomerate", "first reached within 100-130 s"): "P2 first reached at 16.1 s",
    ("conglomerate", "heat when the drone leaves the basin"): "0.28 at 10.8 s (on arrival 0.29)",
    (
        "conglomerate",
        "turns down at P2",
    ): "not measurable: P2 first reached at 16.1 s, under the 20 s the check looks back",
    ("distributed", "comes before 45 s"): "minimum 5921 at 22.5 s, but J after 45 s averages 0.89 of the drop above it",
    ("obstacle", "later than with the same POIs and no box"): "53.6 s with the box, 44.5 s without: ratio 1.20",
}


@pytest.fixture(scope="module")
def claims(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    found, _ = reproduce(out, scenarios=SCENARIOS)
    return found


@pytest.mark.parametrize(
    "scenario, words",
    [
        pytest.param(s, w, marks=pytest.mark.xfail(strict=True, reason=NOT_MET[(s, w)]))
        if (s, w) in NOT_MET
        else (s, w)
        for s, w in CLAIMS
    ],
)
def test_paper_claim(claims, scenario, words):
    [claim] = [c for c in claims if c.scenario == scenario and words in c.claim]
    assert claim.holds, f"{scenario}: '{claim.claim}' does not hold: {claim.measured}"
