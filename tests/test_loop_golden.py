"""The closed loop's trajectory against a golden record (issue 16: a faster loop, the same physics).

`tests/data/loop_golden.npz` holds short seeded flights recorded with the plant, sensors, heat
field and loop as they were before the closed loop was made faster. Every later version must
reproduce them to 1e-9 (positions, attitudes, velocities, ray readings, heats, delivered
wrenches), and the same saturation and contact flags, contact counts and bodies. Two kinds:

- *replay*: a command sequence flown open loop through `Simulation` (the plant, sensors and
  heat field without a controller). One sequence was recorded from the default controller
  (`safe-nmpc`) in closed loop on `conglomerate`, so it is a realistic patrol, but the test does
  not depend on the solver (its HPIPM, its timing); another is built by hand to push the drone
  into the box of `obstacle` and drop it on the floor (contacts).
- *loop*: `sandbox.loop.run` with the `baseline` LQR controller (cheap, deterministic), with
  sensor noise and dropout on, and once with `[disturbances]` on (wind, rotor lag and thrust
  noise, mismatch, one period of latency, estimation noise).

Regenerate deliberately, only when the physics is meant to change (and say so in the commit):

    .venv/bin/python tests/test_loop_golden.py          # writes tests/data/loop_golden.npz
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).parent / "data" / "loop_golden.npz"
#: Absolute tolerance of every float compared (m, rad, m/s, rad/s, heat units, N, N m).
TOL = 1e-9

#: Disturbances of the disturbed case: every kind that is reproducible (latency.solve_time reads
#: the wall clock, so it is left off).
DISTURBED = {
    "disturbances.wind.mean_m_s": [1.0, -0.5, 0.0],
    "disturbances.wind.gust_std_m_s": 0.5,
    "disturbances.wind.gust_time_constant_s": 2.0,
    "disturbances.actuators.rotor_lag_s": 0.03,
    "disturbances.actuators.thrust_noise_std_n": 0.05,
    "disturbances.mismatch.mass_scale": 1.1,
    "disturbances.mismatch.arm_scale": 0.95,
    "disturbances.latency.periods": 1,
    "disturbances.estimation.position_std_m": 0.01,
    "disturbances.estimation.attitude_std_rad": 0.002,
}
NOISY_SENSORS = {"sensors.noise_std_m": 0.02, "sensors.dropout_prob": 0.05}


@dataclass(frozen=True)
class Case:
    name: str
    scenario: str
    duration_s: float
    mode: str  # "replay" (a command sequence through Simulation) or "loop" (sandbox.loop.run)
    controller: str = "baseline"  # loop: flown; replay from a recorded flight: what recorded it
    sets: dict = field(default_factory=dict)
    seed: int = 0
    initial_state: tuple | None = None  # layout S; None: the scenario's start


CASES = (
    Case("conglomerate_nmpc_replay", "conglomerate", 20.0, "replay", controller="safe-nmpc"),
    Case("obstacle_crash_replay", "obstacle", 4.0, "replay", controller="", initial_state=(3.3, 5.0, 1.8)),
    Case("obstacle_baseline_loop", "obstacle", 20.0, "loop", sets=NOISY_SENSORS, seed=3),
    Case("obstacle_disturbed_loop", "obstacle", 15.0, "loop", sets={**DISTURBED, **NOISY_SENSORS}, seed=7),
)


def _scenario(case: Case):
    from sandbox.scenario import load_scenario

    return load_scenario(case.scenario, dict(case.sets))


def _initial_state(case: Case):
    from sandbox.model.layout import make_state

    if case.initial_state is None:
        return None
    return make_state(pos_m=case.initial_state, vel_m_s=(1.0, 0.0, 0.0))


def crash_commands(scenario, n: int) -> np.ndarray:
    """Hover thrust while the drone coasts at 1 m/s into the box, then a roll-and-pitch kick
    that saturates rotors at little thrust, so it tumbles onto the floor: contacts with both
    bodies, and saturation."""
    mg = scenario.params.drone.hover_thrust_n
    u = np.zeros((n, 4))
    u[:, 0] = mg
    late = np.arange(n) >= n // 3
    u[late, 0] = 0.1 * mg
    u[late, 1:] = (0.3, -0.4, 0.02)
    return u


def replay(case: Case, u_cmd: np.ndarray) -> dict[str, np.ndarray]:
    """Fly `u_cmd` (one row per control period) through `Simulation`; what each period gave."""
    from sandbox.sim.simulation import Simulation

    scenario = _scenario(case)
    rows: dict[str, list] = {k: [] for k in ("state", "observed", "distances_m", "heat", "u_applied")}
    rows.update({k: [] for k in ("saturated", "n_contacts", "contact_force_n", "contact_bodies", "wind_force_n")})
    with Simulation(scenario) as sim:
        obs = sim.reset(case.seed, _initial_state(case))
        rows["state"].append(sim.true_state.copy())
        rows["observed"].append(obs.state.copy())
        rows["distances_m"].append(obs.distances_m.copy())
        rows["heat"].append(obs.heat.copy())
        for u in u_cmd:
            step = sim.step(u)
            r = step.report
            rows["state"].append(sim.true_state.copy())
            rows["observed"].append(step.after.state.copy())
            rows["distances_m"].append(step.after.distances_m.copy())
            rows["heat"].append(step.after.heat.copy())
            rows["u_applied"].append(r.u_applied.copy())
            rows["saturated"].append(r.saturated)
            rows["n_contacts"].append(len(r.contacts))
            rows["contact_force_n"].append(float(sum(c.normal_force_n for c in r.contacts)))
            # the set of bodies touched, as a bit mask of their ids
            rows["contact_bodies"].append(sum(1 << b for b in {c.body_id for c in r.contacts}))
            rows["wind_force_n"].append(r.wind_force_n.copy())
    return {k: np.array(v) for k, v in rows.items()}


LOOP_ARRAYS = ("state", "u_cmd", "u_applied", "saturated", "heat", "distances_m", "contact")


def fly(case: Case) -> dict[str, np.ndarray]:
    """`sandbox.loop.run` of the case's controller: the log's arrays (and its extras)."""
    from sandbox.control.registry import make_controller, scenario_settings
    from sandbox.loop import run

    scenario = _scenario(case)
    controller = make_controller(case.controller, scenario_settings(scenario.controller, case.controller))
    data = run(scenario, controller, case.duration_s, seed=case.seed, initial_state=_initial_state(case))
    out = {name: np.asarray(getattr(data, name)) for name in LOOP_ARRAYS}
    out.update({f"extra_{k}": np.asarray(v) for k, v in data.extras.items()})
    return out


def commands(case: Case, golden: dict | None = None) -> np.ndarray:
    """The command sequence of a replay case: stored in the golden file, or built by hand."""
    if golden is not None and f"{case.name}/u_cmd" in golden:
        return golden[f"{case.name}/u_cmd"]
    scenario = _scenario(case)
    n = round(case.duration_s / scenario.params.sim.control_period_s)
    if case.controller:
        recorded = fly(case)  # the controller in closed loop; its commands (the last row is NaN)
        return recorded["u_cmd"][:n]
    return crash_commands(scenario, n)


def record(case: Case, golden: dict | None = None) -> dict[str, np.ndarray]:
    if case.mode == "replay":
        u = commands(case, golden)
        return {"u_cmd": u, **replay(case, u)}
    return fly(case)


def write_golden(path: Path = GOLDEN) -> None:
    """Record every case with the code as it is and write them to `path` (deliberately only)."""
    out = {}
    for case in CASES:
        for key, value in record(case).items():
            out[f"{case.name}/{key}"] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **out)


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    if not GOLDEN.is_file():
        pytest.fail(f"{GOLDEN} is missing: regenerate with `.venv/bin/python tests/test_loop_golden.py`")
    with np.load(GOLDEN) as f:
        return {k: f[k] for k in f.files}


def check_equal(case: Case, got: dict[str, np.ndarray], golden: dict[str, np.ndarray]) -> None:
    keys = sorted(k.split("/", 1)[1] for k in golden if k.startswith(case.name + "/"))
    assert keys, f"no golden arrays for {case.name}"
    assert sorted(got) == keys
    for key in keys:
        want, have = golden[f"{case.name}/{key}"], got[key]
        assert have.shape == want.shape, f"{case.name}/{key}: shape {have.shape} != {want.shape}"
        if want.dtype == bool or key in ("n_contacts", "contact_bodies", "saturated", "contact"):
            np.testing.assert_array_equal(have, want, err_msg=f"{case.name}/{key}")
        else:
            np.testing.assert_allclose(have, want, rtol=0, atol=TOL, err_msg=f"{case.name}/{key}")


def test_golden_cases_exercise_what_they_claim(golden):
    """The record is not trivial: the patrol moves, the crash touches both bodies, the loops
    saturate or not, the noisy sensors drop readings, the disturbed case feels the wind."""
    moved = np.ptp(golden["conglomerate_nmpc_replay/state"][:, :2], axis=0)
    assert np.all(moved > 1.0)  # m: a patrol, not a hover
    bodies = np.bitwise_or.reduce(golden["obstacle_crash_replay/contact_bodies"])
    assert bin(int(bodies)).count("1") == 2  # the box and the floor
    assert golden["obstacle_crash_replay/n_contacts"].sum() > 10
    assert golden["obstacle_crash_replay/saturated"].any()
    d = golden["obstacle_baseline_loop/distances_m"]
    assert np.any(d == 12.0) and np.any((d > 0) & (d < 12.0))  # dropouts and hits
    wind = golden["obstacle_disturbed_loop/extra_dist_wind_force_n"][:-1]
    assert np.all(np.linalg.norm(wind, axis=1) > 0)


@pytest.mark.parametrize("case", [c for c in CASES if c.mode == "replay"], ids=lambda c: c.name)
def test_replayed_commands_fly_the_golden_trajectory(case, golden):
    check_equal(case, record(case, golden), golden)


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c in CASES if c.mode == "loop"], ids=lambda c: c.name)
def test_closed_loop_flies_the_golden_trajectory(case, golden):
    check_equal(case, record(case, golden), golden)


def _rk4_of_heat_rates(xi, a, b, dt_s, pois, heat):
    """HeatField.step as first written: RK4 through four `model.heat.heat_rates` calls."""
    from sandbox.model.heat import heat_rates

    mid = 0.5 * (a + b)
    k1 = heat_rates(a, xi, pois, heat)
    k2 = heat_rates(mid, xi + dt_s / 2 * k1, pois, heat)
    k3 = heat_rates(mid, xi + dt_s / 2 * k2, pois, heat)
    k4 = heat_rates(b, xi + dt_s * k3, pois, heat)
    return np.clip(xi + dt_s / 6 * (k1 + 2 * k2 + 2 * k3 + k4), 0.0, heat.xi_max)


@pytest.mark.parametrize("seed", range(4))
def test_heat_field_step_is_rk4_of_heat_rates_bit_for_bit(seed):
    """`HeatField.step` reuses the distances and h_inc across RK4's stages and composes the law
    from constants it computes once; over a seeded family of POI counts (1 to 130: NumPy's SIMD
    loops and their tails), layouts, gains, heat settings (sigma range, xi_max, normalised or
    not), initial heats outside [0, xi_max], steps and flown segments it gives exactly the heat
    of RK4 through `heat_rates` (the shared law), so the golden record cannot drift from the law."""
    from sandbox.model.heat import POIGains
    from sandbox.params import HeatParams
    from sandbox.sim.heatfield import HeatField

    rng = np.random.default_rng(seed)
    for _ in range(50):
        n = int(rng.integers(1, 131))
        pois = POIGains(
            xy_m=rng.uniform(0, 20, (n, 2)),
            k_inc=rng.uniform(0.1, 2, n),
            k_dec=rng.uniform(0.5, 5, n),
            k_sigma=rng.uniform(0.2, 2, n),
            l_max_m=rng.uniform(5, 15, n),
        )
        heat = HeatParams(
            sigma_min_m=float(rng.uniform(0.2, 1.0)),
            sigma_max_m=float(rng.uniform(1.0, 3.0)),
            xi_max=float(rng.uniform(0.5, 2.0)),
            gaussian_normalised=bool(rng.integers(2)),
            rate_factor=float(rng.uniform(0.01, 1.0)),
        )
        field = HeatField(pois, heat, rng.uniform(-0.2, 1.2 * heat.xi_max, n))
        a = np.append(rng.uniform(0, 20, 2), 1.8)  # (x, y, z): the field uses x and y
        for _ in range(5):
            b = a + np.append(rng.normal(0, 0.3, 2), 0.0)
            dt_s = float(rng.choice([0.05, rng.uniform(0.001, 1.0)]))
            want = _rk4_of_heat_rates(field.xi.copy(), a[:2], b[:2], dt_s, pois, heat)
            assert field.step(a, b, dt_s).tobytes() == want.tobytes()
            a = b


def test_run_log_csv_is_the_per_value_formatting(tmp_path):
    """`save_run` formats the CSV a row at a time; the text is exactly what formatting every
    value with f"{v:.9g}" through csv.writer gives (NaN rows, -0, inf, tiny and huge values)."""
    import csv

    from sandbox.control.registry import make_controller
    from sandbox.log import csv_columns, save_run
    from sandbox.loop import run
    from sandbox.scenario import load_scenario

    data = run(load_scenario("obstacle", NOISY_SENSORS), make_controller("baseline"), 2.0, seed=3)
    data.state[5, 3], data.state[6, 4], data.cost[7], data.cost[8] = -0.0, np.inf, 1e-300, 123456789012.0
    save_run(data, tmp_path)
    table = np.column_stack([getattr(data, name) for name in data.ALL_ARRAYS])
    with open(tmp_path / "want.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(csv_columns(data))
        writer.writerows([[f"{v:.9g}" for v in row] for row in table])
    got = (tmp_path / "trajectory.csv").read_text()
    assert got == (tmp_path / "want.csv").read_text() and "nan" in got and "-0," in got


def test_loop_timing_accounts_for_the_run():
    """`run(timing=...)` says where the wall time went: every part measured, the parts within
    the stepping, set-up plus stepping the whole, the simulated time the run's (no speed is
    asserted: the figures depend on the machine)."""
    from sandbox.control.registry import make_controller
    from sandbox.loop import LoopTiming, run
    from sandbox.scenario import load_scenario

    timing = LoopTiming()
    run(load_scenario("obstacle"), make_controller("baseline"), 2.0, timing=timing)
    parts = (timing.controller_s, timing.plant_s, timing.sensors_s, timing.heat_s)
    assert timing.simulated_s == pytest.approx(2.0) and timing.setup_s > 0 and all(v > 0 for v in parts)
    assert timing.setup_s + timing.stepping_s == pytest.approx(timing.total_s)
    assert sum(parts) + timing.other_s == pytest.approx(timing.stepping_s) and timing.other_s > 0
    assert timing.real_time_factor == pytest.approx(2.0 / timing.stepping_s)
    assert timing.summary().startswith("2 s simulated in ")


@pytest.mark.slow  # it draws the run's figures: seconds, more on a loaded machine
def test_recon_run_prints_the_real_time_factor_after_the_verdict_and_before_the_figures(tmp_path, capsys):
    """The user sees the verdict and the real-time factor before the figures are drawn."""
    from sandbox.cli.main import main

    assert (
        main(
            ["run", "obstacle", "--controller", "baseline", "--duration", "1", "--out", str(tmp_path / "r"), "--quiet"]
        )
        == 0
    )
    lines = capsys.readouterr().out.splitlines()
    verdict = next(i for i, line in enumerate(lines) if line.startswith("VERDICT: "))
    assert lines[verdict + 1].startswith("1 s simulated in ") and "real-time factor" in lines[verdict + 1]
    assert lines[verdict + 2].startswith("figures: ")


def test_loop_bench_splits_the_wall_time_and_compares_two_runs():
    """`recon bench --loop`'s measurement: every component timed, their sum the wall time, the
    medians over the repeats, and a saved run printed beside with its ratio."""
    from sandbox.bench.loop import COMPONENTS, format_loop, measure_loop

    result = measure_loop("obstacle", 1.0, "baseline", repeats=2)
    assert len(result["runs"]) == 2 and result["duration_s"] == pytest.approx(1.0)
    for r in result["runs"]:
        assert all(r[c] > 0 for c in COMPONENTS)
        assert sum(r[c] for c in COMPONENTS) == pytest.approx(r["wall"])
    m = result["median"]
    assert m["rtf"] == pytest.approx(1.0 / m["steps"])
    before = {**result, "median": {k: 2 * v for k, v in m.items()}}
    text = format_loop(result, against=before)
    assert "before/after" in text and text.count("2.00x") == len(COMPONENTS)
    with pytest.raises(ValueError, match="repeats"):
        measure_loop("obstacle", 1.0, "baseline", repeats=0)


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    write_golden()
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size / 1024:.0f} KB)")  # noqa: T201 (a script's output)
