"""acados as a peer of `recon bench` (sandbox/bench/acados_peer.py, acados_runner.py).

The export is checked without acados: the stage function and the constraint rows the peer is
given against the OCP's own (F, the half-spaces' violations) on seeded random points. The peer
itself (acados in `.venv-acados`, `make acados`) is checked when it is installed: its first inputs
against the default's on the same states, and the CLI's refusals either way.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from sandbox.bench import acados_peer
from sandbox.bench.states import load_states
from sandbox.cli import main
from sandbox.cli.common import EXIT_USER_ERROR
from sandbox.control.nmpc import NMPC
from sandbox.scenario import load_scenario


def _peer_missing_reason() -> str | None:
    try:
        acados_peer.check_installed()
    except acados_peer.PeerUnavailable as exc:
        return f"the acados peer is not installed here ({exc})"
    return None


@pytest.fixture(scope="module")
def wall_nmpc(tmp_path_factory):
    """The default NMPC reset on `wall` (half-spaces in its OCP), the stage function uncompiled."""
    ctrl = NMPC(solver="rti-hpipm-direct", compile_stage=False, cache_dir=str(tmp_path_factory.mktemp("cache")))
    ctrl.reset(load_scenario("wall"))
    return ctrl


def test_exported_stage_function_is_F_on_the_kept_states(wall_nmpc):
    """f_disc(x, u, p) = F(zeta, u, q)[keep] for any value of the eliminated ray distances: the
    premise of dropping them from acados' state (they drive neither iota nor xi)."""
    desc = acados_peer.describe_ocp(wall_nmpc)
    f_disc = ca.Function.deserialize(desc["f_disc"])
    F, keep = wall_nmpc.ocp.model.F, np.asarray(desc["keep"])
    rng = np.random.default_rng(16)
    q = wall_nmpc.stage_params(np.zeros(wall_nmpc.ocp.nz))
    P = np.zeros(desc["npar"])
    P[: desc["nq"]] = q
    assert len(keep) < wall_nmpc.ocp.nz  # the rays were eliminated (frozen rays, the default)
    for _ in range(5):
        zeta = rng.normal(size=wall_nmpc.ocp.nz)
        zeta[2] = 1.5 + rng.random()  # altitude above the floor, as in flight
        u = wall_nmpc.u_hover + rng.normal(scale=0.1, size=4)
        ref = np.asarray(F(zeta, u, q)).ravel()[keep]
        got = np.asarray(f_disc(zeta[keep], u, P)).ravel()
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


def test_exported_rows_are_the_ocp_half_spaces(wall_nmpc):
    """h(x, p) >= 0 row for row is the OCP's half-space n . p >= b: max(0, -h) is its violation."""
    desc = acados_peer.describe_ocp(wall_nmpc)
    h = ca.Function.deserialize(desc["h"])
    hs = wall_nmpc.ocp.constraints.halfspaces
    assert hs is not None and desc["nh"] == hs.n_rows  # obstacles "map": no ray bounds, only half-spaces
    N, keep = wall_nmpc.ocp.N, np.asarray(desc["keep"])
    rng = np.random.default_rng(5)
    rows = hs.empty(N)
    ang = rng.uniform(-np.pi, np.pi, size=(N, hs.n_rows))
    rows[:, :, 0], rows[:, :, 1], rows[:, :, 2] = np.cos(ang), np.sin(ang), rng.normal(size=(N, hs.n_rows))
    zeta0 = np.zeros(wall_nmpc.ocp.nz)
    P = acados_peer.stage_parameters(desc, zeta0, wall_nmpc.stage_params(zeta0), rows, wall_nmpc)
    Z = rng.normal(scale=3.0, size=(wall_nmpc.ocp.nz, N + 1))
    viol = hs.violations(Z, rows)  # (n_rows, N), nodes 1..N
    for k in range(1, N + 1):
        hk = np.asarray(h(Z[keep, k], P[k])).ravel()
        np.testing.assert_allclose(np.maximum(0.0, -hk), viol[:, k - 1], rtol=0, atol=1e-12)
    # node 0 has no half-spaces in the OCP: its rows are inactive
    assert np.all(np.asarray(h(Z[keep, 0], P[0])).ravel() > 0)


def test_peer_refuses_unknown_values_listing_the_allowed_ones(capsys):
    with pytest.raises(ValueError, match=r"unknown --peer 'ipopt'; choose from: acados"):
        acados_peer.check_peer("ipopt")
    assert main(["bench", "--peer", "nope", "--no-closed-loop"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["recon: error: unknown --peer 'nope'; choose from: " + ", ".join(acados_peer.PEERS)]


def test_missing_peer_says_how_to_install_it(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("RECON_ACADOS_PYTHON", str(tmp_path / "no-venv" / "bin" / "python"))
    assert main(["bench", "--peer", "acados", "--quick", "--no-closed-loop"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "make acados" in err[0], err


@pytest.mark.slow
def test_acados_inputs_agree_with_the_default(tmp_path):
    """The same OCP, solved two ways: with both QPs solved tightly (qp_tol 1e-9) acados' first
    inputs equal the default's on windows of `conglomerate` and `wall` (half-spaces), cold start
    and warm steps. (At the default's qp_tol 1e-6 they differ by about 1e-2 N: docs/speed.md.)"""
    reason = _peer_missing_reason()
    if reason:
        pytest.skip(reason)
    segs = load_states()
    segs = [s for s in segs if s.name in ("conglomerate_0", "wall_1")]
    tight = acados_peer.run_peer(
        segs, 4, cache_dir=str(tmp_path), changes={"qp_tol": 1e-9, "qp_tol_comp": None}, reference=False
    )
    assert tight["failures"] == 0 and tight["n_steps"] == 2 * 3
    shifted = tight["variants"]["acados"]
    assert shifted["du0_default"]["max"] < 1e-3, shifted["du0_default"]
    for w in tight["windows"]:
        c, py = np.asarray(w["acados"]["c_ms"]), np.asarray(w["acados"]["py_ms"])
        assert np.all(c > 0) and np.all(py >= c)  # the C call is inside the step's wall time
