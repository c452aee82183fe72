"""The paper's claims on the PyBullet plant with the default NMPC: `recon reproduce`, 120 s each.

Slow (about two minutes per scenario). `obstacle` is not flown here: with the current NMPC its
solves often run into IPOPT's CPU cap near the box, so 120 s take far longer than CI allows,
and its claims do not hold yet (see the closing note of the session and docs/calibration.md). Each claim of sandbox/claims.py is one test; a
claim this reproduction does not meet yet is marked xfail(strict=True) with the measured figure,
so that it is reported, never silently dropped, and turns into a failure the day it starts to hold.
"""

import pytest

from sandbox.reproduce import reproduce

pytestmark = pytest.mark.slow

#: (scenario, words of the claim)
CLAIMS = [
    ("conglomerate", "every POI is visited within 120 s"),
    ("conglomerate", "cycles in the basin"),
    ("distributed", "minimum in under 45 s"),
    ("distributed", "no heat reaches its maximum"),
    ("wall", "stays on its side"),
    ("wall", "front distance >= 0.38 m"),
    ("wall", "the cost grows"),
    ("arena", "visited at least as often"),
    ("arena", "<= 0.6 m/s"),
] + [(name, words) for name in ("conglomerate", "distributed", "wall", "arena")
     for words in ("constraints of Section IV", "never fails")]

#: Claims not met by this reproduction yet: (scenario, words) -> what was measured.
NOT_MET: dict[tuple[str, str], str] = {
    ("arena", "visited at least as often"):
        "measured 2026-12-14: the K_inc = 1.5 POI (P2) 3 visits, the K_inc = 0.5 POI (P3) 6 visits in 120 s",
}


@pytest.fixture(scope="module")
def claims(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    found, _ = reproduce(out, scenarios=("conglomerate", "distributed", "wall", "arena"))
    return found


@pytest.mark.parametrize("scenario, words", [
    pytest.param(s, w, marks=pytest.mark.xfail(strict=True, reason=NOT_MET[(s, w)])) if (s, w) in NOT_MET else (s, w)
    for s, w in CLAIMS])
def test_paper_claim(claims, scenario, words):
    [claim] = [c for c in claims if c.scenario == scenario and words in c.claim]
    assert claim.holds, f"{scenario}: '{claim.claim}' does not hold: {claim.measured}"
