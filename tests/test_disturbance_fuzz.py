"""Hostile physics: seeded random combinations of wind, model error, rotor lag, thrust noise,
estimation noise and delay, far past the robustness matrix's levels, on random generated worlds
and the shipped ones. Many of these flights crash, and that is allowed; what is not allowed is a
crash that escapes as an exception, or one that reads as a success.

Each flight's log is checked against the verdict independently: a contact step, a non-finite
state, a position under the floor or outside the map must each carry its code, and a run with
any of them is never OK, neither in the verdict nor in a robustness cell.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from sandbox import robustness as rb
from sandbox import worldgen
from sandbox.control.registry import make_controller, scenario_settings
from sandbox.loop import run
from sandbox.model.layout import S
from sandbox.scenario import load_scenario
from sandbox.verdict import FLOOR_Z_M, verdict

SHIPPED = ("conglomerate", "obstacle", "wall", "distributed", "arena")
CONTROLLERS = ("comp-safe-nmpc", "tsp")
SEEDS = range(6)
DURATION_S = 4.0


def hostile_overrides(rng: np.random.Generator) -> dict:
    """A random mix of disturbances, each kind on with some probability, log-uniform magnitudes up
    to about 5x the matrix's levels (mass and inertia from x0.3 to x3)."""
    o: dict = {}

    def on(p: float) -> bool:
        return bool(rng.random() < p)

    if on(0.6):
        o["disturbances.wind.mean_m_s"] = [float(v) for v in rng.uniform(-1, 1, 3) * 10 ** rng.uniform(-1, 1)]
    if on(0.4):
        o["disturbances.wind.gust_std_m_s"] = float(10 ** rng.uniform(-1, 0.7))
        o["disturbances.wind.gust_time_constant_s"] = float(10 ** rng.uniform(-1.5, 1))
    for key, p, span in (("mass_scale", 0.5, 0.5), ("inertia_scale", 0.4, 0.5), ("arm_scale", 0.3, 0.3),
                         ("rotor_max_scale", 0.3, 0.3)):  # fmt: skip
        if on(p):
            o[f"disturbances.mismatch.{key}"] = float(10 ** rng.uniform(-span, span))
    if on(0.4):
        o["disturbances.actuators.rotor_lag_s"] = float(10 ** rng.uniform(-2.5, -0.7))
    if on(0.3):
        o["disturbances.actuators.thrust_noise_std_n"] = float(10 ** rng.uniform(-2, 0))
    if on(0.4):
        o["disturbances.estimation.position_std_m"] = float(10 ** rng.uniform(-3, -1))
        o["disturbances.estimation.attitude_std_rad"] = float(10 ** rng.uniform(-3, -1.3))
    if on(0.3):
        o["disturbances.latency.periods"] = int(rng.integers(0, 5))
    return o


def hostile_case(seed: int, tmp_path) -> tuple[object, dict]:
    rng = np.random.default_rng(seed)
    overrides = hostile_overrides(rng)
    kinds = list(worldgen.KINDS)
    pick = int(rng.integers(len(kinds) + len(SHIPPED)))
    if pick < len(kinds):
        source = worldgen.generate(kinds[pick], seed, tmp_path / f"{kinds[pick]}-{seed}").source
    else:
        source = SHIPPED[pick - len(kinds)]
    return load_scenario(source, overrides), overrides


def test_the_family_is_hostile_and_varied():
    """The generator is not a no-op: every draw changes something, and the family covers every
    kind of disturbance (a generator that drew nothing would make the test below vacuous)."""
    draws = [hostile_overrides(np.random.default_rng(s)) for s in range(40)]
    assert all(draws)
    sections = {key.split(".")[1] for d in draws for key in d}
    assert sections == {"wind", "mismatch", "actuators", "estimation", "latency"}
    assert any(d.get("disturbances.mismatch.mass_scale", 1) < 0.5 for d in draws)


def independent_failures(scenario, data) -> set[str]:
    """The failure codes a log must carry, found here from the raw log, not by the verdict."""
    codes = set()
    state = data.state
    finite = np.isfinite(state).all(axis=1)
    if not finite.all():
        codes.add("non-finite")
    state = state[: int(np.argmin(finite)) if not finite.all() else len(state)]
    if data.contact.any():
        codes.add("contact")
    if (state[:, S.Z] < FLOOR_Z_M).any():
        codes.add("below-floor")
    side_x, side_y = scenario.map_size_m
    x, y = state[:, S.X], state[:, S.Y]
    if ((x < 0) | (x > side_x) | (y < 0) | (y > side_y)).any():
        codes.add("left-map")
    return codes


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_a_hostile_flight_never_raises_and_never_reads_as_a_success(seed, tmp_path):
    scenario, overrides = hostile_case(seed, tmp_path)
    for name in CONTROLLERS:
        controller = make_controller(name, scenario_settings(scenario.controller, name))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a tumbling drone's arithmetic may overflow; it must not raise
            data = run(scenario, controller, duration_s=DURATION_S, seed=seed)
        assert len(data.t_s) == round(DURATION_S / scenario.params.sim.control_period_s) + 1
        v = verdict(data)
        must = independent_failures(scenario, data)
        assert must <= set(v.codes), (name, overrides, must, v.codes)
        if must:
            assert not v.ok and v.label.startswith("FAILED")


@pytest.mark.slow
def test_a_robustness_cell_of_a_crash_is_a_failed_cell():
    """The matrix's own reading of a flight past the default's envelope (inertia x 0.4, where the
    rates break their bound within the first periods, docs/robustness.md): the cell is FAILED,
    judged against its own undisturbed run, and names the broken bound."""
    ref = rb.fly_case(rb.Job("conglomerate", "comp-safe-nmpc", rb.REFERENCE, 0.0, 6.0))
    cell = rb.fly_case(rb.Job("conglomerate", "comp-safe-nmpc", "inertia-30", 2.0, 6.0))
    rb.judge(ref, ref)
    rb.judge(cell, ref)
    assert ref.ok, ref.reasons
    assert cell.verdict.startswith("FAILED") and cell.bounds_broken
    assert not cell.ok and any(r.startswith("bound: ") for r in cell.reasons)
