"""The Gymnasium environments of sandbox/envs: the same model as loop.run, checked by numbers.

- every registered id (and the settings' variants) passes Gymnasium's check_env, with no warning
  but the two the environment accepts by design (docs/gym.md);
- a controller flown as a policy through the environment gives loop.run's trajectory: the
  baseline on seeded generated worlds with sensor noise (fast), the NMPC on conglomerate (slow);
- random-policy episodes terminate with the reason sandbox.verdict gives their log;
- the reward is minus the trapezoid integral of the logged summed heat; seeding is reproducible.

Skipped when gymnasium (the `gym` extra) is not installed; `import sandbox` must work without it.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from sandbox.control.registry import make_controller
from sandbox.loop import run
from sandbox.metrics import mean_summed_heat
from sandbox.scenario import list_scenarios, load_scenario
from sandbox.verdict import verdict

HAVE_GYM = importlib.util.find_spec("gymnasium") is not None
needs_gym = pytest.mark.skipif(not HAVE_GYM, reason="gymnasium is not installed (pip install -e '.[gym]')")

if HAVE_GYM:
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import sandbox.envs
    from sandbox.envs import FAILURE_CODES, SCENARIO_ID, ControllerPolicy, EnvSettings, ReconEnv, env_id

#: check_env's advice the environment does not follow, on purpose (docs/gym.md, "Spaces"): the
#: state is unbounded (a crash can put it anywhere) and the wrench is in N and N m, not [-1, 1]
ACCEPTED_WARNINGS = (
    "observation space minimum value is -infinity",
    "observation space maximum value is infinity",
    "we recommend using a symmetric and normalized space",
)
NOISY = {"sensors.noise_std_m": 0.05, "sensors.dropout_prob": 0.1}


def fly(env, policy, seed):
    """One episode: observations' states, rewards, the last info and termination flags."""
    obs, info = env.reset(seed=seed)
    states, rewards = [obs["state"]], []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        assert env.observation_space.contains(obs)  # the last one of a crash too
        states.append(obs["state"])
        rewards.append(reward)
        if terminated or truncated:
            return np.array(states), np.array(rewards), info, terminated, truncated


def random_policy(env, seed):
    env.action_space.seed(seed)
    return lambda obs, info: env.action_space.sample()


def test_import_sandbox_without_gymnasium():
    """The core never needs gymnasium; sandbox.envs says how to get it."""
    code = (
        "import sys; sys.modules['gymnasium'] = None\n"
        "import sandbox, sandbox.loop, sandbox.cli, sandbox.sim.simulation\n"
        "try:\n    import sandbox.envs\nexcept ModuleNotFoundError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "sandbox.envs needs gymnasium" in out.stdout and "[gym]" in out.stdout


@needs_gym
def test_one_id_per_scenario_and_one_for_any_file():
    ids = sandbox.envs.registered_ids()
    assert ids == [env_id(name) for name, _ in list_scenarios()] + [SCENARIO_ID]
    assert "recon/Conglomerate-v0" in ids and len(ids) == len(list_scenarios()) + 1
    assert all(i in gym.registry for i in ids)
    assert env_id("arena_big") == "recon/ArenaBig-v0"


def _check(env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ACCEPTED_WARNINGS)]
    assert unexpected == []


@needs_gym
@pytest.mark.parametrize("name", [name for name, _ in list_scenarios()])
def test_check_env_passes_on_every_scenario_id(name):
    env = gym.make(env_id(name), render_mode="rgb_array")
    try:
        _check(env)
    finally:
        env.close()


@needs_gym
@pytest.mark.parametrize(
    "settings", [{"observation": "zeta"}, {"action": "velocity"}, {"terminal_cost": "none", "duration_s": 1.0}]
)
def test_check_env_passes_on_each_setting(settings):
    env = gym.make("recon/Wall-v0", **settings)
    try:
        _check(env)
    finally:
        env.close()


@needs_gym
def test_scenario_id_flies_any_toml_and_says_when_it_has_none(tmp_path):
    from sandbox.worldgen import generate

    world = generate("corridor", seed=1, out_dir=tmp_path / "corridor")
    env = gym.make(SCENARIO_ID, scenario=str(world.source))
    try:
        _check(env)
        assert env.unwrapped.scenario.obstacles == world.obstacles
    finally:
        env.close()
    with pytest.raises(ValueError, match="ReconEnv needs a scenario"):
        gym.make(SCENARIO_ID)


@needs_gym
@pytest.mark.parametrize(
    ("field", "bad"), [("observation", "flat"), ("action", "Wrench"), ("terminal_cost", "zero"), ("observation", None)]
)
def test_settings_refuse_unknown_values_listing_the_allowed_ones(field, bad):
    with pytest.raises(ValueError, match=rf"EnvSettings\.{field} must be one of '.*', got {bad!r}"):
        EnvSettings(**{field: bad})


@needs_gym
def test_unknown_setting_render_mode_and_numbers_are_refused():
    with pytest.raises(ValueError, match=r"unknown setting.*horizon.*the settings are: scenario"):
        ReconEnv("wall", horizon=3)
    with pytest.raises(ValueError, match="render_mode must be one of None, 'rgb_array', got 'human'"):
        ReconEnv("wall", render_mode="human")
    for field, bad in (("duration_s", -1.0), ("duration_s", "10"), ("render_width_px", 0), ("render_height_px", 2.5)):
        with pytest.raises(ValueError, match=rf"EnvSettings\.{field} must be a positive"):
            EnvSettings(**{field: bad})


@needs_gym
@pytest.mark.parametrize("kind", ["boxes", "corridor", "pillars"])
def test_baseline_as_a_policy_flies_loop_runs_trajectory(kind, tmp_path):
    """The shared step: same scenario, seed and duration, noisy sensors, equal logs."""
    from sandbox.worldgen import generate

    world = generate(kind, seed=2, out_dir=tmp_path / kind)
    scenario = load_scenario(world.source, NOISY)
    ref = run(scenario, make_controller("baseline"), 3.0, seed=7)
    env = gym.make(SCENARIO_ID, scenario=str(world.source), overrides=NOISY, duration_s=3.0)
    policy = ControllerPolicy(make_controller("baseline"), env)
    obs, info = env.reset(seed=7)
    policy.reset()
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        if terminated or truncated:
            break
    log = env.unwrapped.run_data()
    env.close()
    assert truncated and not terminated
    assert log.state.shape == ref.state.shape == (61, 12)
    assert np.max(np.abs(log.state - ref.state)) <= 1e-9
    for name in ("distances_m", "heat", "u_cmd", "u_applied", "contact"):
        np.testing.assert_array_equal(getattr(log, name), getattr(ref, name), err_msg=name)
    assert np.any(ref.distances_m < scenario.params.sensors.max_range_m)  # the rays saw something


@needs_gym
@pytest.mark.slow
@pytest.mark.parametrize(("name", "duration_s"), [("conglomerate", 10.0), ("wall", 3.0)])
def test_nmpc_as_a_policy_flies_recon_runs_trajectory(name, duration_s):
    """The acceptance check: the NMPC through the environment = loop.run (what `recon run` calls),
    to 1e-9 on every state; the return is -T J of the run's summary."""
    scenario = load_scenario(name)
    settings = scenario.controller.get("nmpc", {})
    ref = run(scenario, make_controller("nmpc", settings), duration_s, seed=0)
    env = gym.make(env_id(name), duration_s=duration_s)
    policy = ControllerPolicy(make_controller("nmpc", settings), env)
    obs, info = env.reset(seed=0)
    policy.reset()
    states, ret = [obs["state"]], 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        states.append(obs["state"])
        ret += reward
        if terminated or truncated:
            break
    env.close()
    assert truncated and not terminated
    states = np.array(states)
    assert states.shape == ref.state.shape
    assert np.max(np.abs(states - ref.state)) <= 1e-9
    T = ref.t_s[-1] - ref.t_s[0]
    assert ret == pytest.approx(-mean_summed_heat(ref) * T, rel=1e-12)


@needs_gym
@pytest.mark.parametrize("name", ["conglomerate", "obstacle", "wall"])
def test_random_policy_terminates_with_the_verdicts_reason(name):
    env = gym.make(env_id(name))
    base = env.unwrapped
    reasons = set()
    try:
        for seed in range(4):
            states, _, info, terminated, truncated = fly(env, random_policy(env, seed), seed)
            log = base.run_data()
            assert terminated and not truncated
            assert info["failure"] and set(info["failure"]) <= set(FAILURE_CODES)
            # the environment stopped at the first failure: the log's verdict names the same ones
            v = verdict(log)
            assert [c for c in v.codes if c in FAILURE_CODES] == info["failure"]
            # ... and it stopped at the first: the rows before hold no failure
            head = verdict(log.head(len(log.t_s) - 1))
            assert not set(head.codes) & {"non-finite", "below-floor", "left-map"}
            assert not log.contact[:-2].any()
            x = states[-1]
            size = base.scenario.map_size_m
            assert ("left-map" in info["failure"]) == (not (0 <= x[0] <= size[0] and 0 <= x[1] <= size[1]))
            assert ("below-floor" in info["failure"]) == (x[2] < 0.0)
            assert ("contact" in info["failure"]) == bool(info["contacts"]) == bool(log.contact[-2])
            reasons.update(info["failure"])
    finally:
        env.close()
    assert reasons & {"contact", "below-floor"}  # some episode ended on the floor or a wall


@needs_gym
@pytest.mark.parametrize("terminal_cost", ["worst-heat", "none"])
def test_reward_is_minus_the_summed_heat_times_dt(terminal_cost):
    """r_k = -(dt / 2)(sum xi_k + sum xi_k+1) on the logged heats; a terminated episode is also
    charged its unflown steps at the worst heat (N_xi xi_max each), unless terminal_cost is none."""
    env = gym.make("recon/Distributed-v0", terminal_cost=terminal_cost)
    base = env.unwrapped
    _, rewards, _, terminated, _ = fly(env, random_policy(env, 3), 3)
    heat_sum = base.run_data().heat.sum(axis=1)
    env.close()
    assert terminated
    expected = -0.5 * base.dt_s * (heat_sum[:-1] + heat_sum[1:])
    if terminal_cost == "worst-heat":
        unflown = base.n_steps - len(rewards)
        expected[-1] -= unflown * base.dt_s * base.layout.n_xi * base.params.heat.xi_max
        assert unflown > 0
    np.testing.assert_allclose(rewards, expected, rtol=1e-12, atol=0.0)


@needs_gym
def test_same_seed_same_observations_other_seed_other_readings():
    env = gym.make("recon/Wall-v0", overrides=NOISY)
    try:
        first = env.reset(seed=11)[0]
        again = env.reset(seed=11)[0]
        other = env.reset(seed=12)[0]
    finally:
        env.close()
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    assert not np.array_equal(first["distances_m"], other["distances_m"])  # the seed reaches the noise


@needs_gym
def test_an_episode_replays_exactly_after_a_crash():
    """Reusing the plant across resets leaves nothing behind: replaying a random episode's actions
    after it crashed, in the same environment and in a fresh one, gives the same states."""
    env = gym.make("recon/Wall-v0", overrides=NOISY)
    actions = []
    sample = random_policy(env, 1)

    def recorded(obs, info):
        actions.append(sample(obs, info))
        return actions[-1]

    states, _, info, terminated, _ = fly(env, recorded, 1)
    assert terminated and info["contacts"] == ["floor_10x10"]  # it hit the floor
    replay = iter(actions)
    again, *_ = fly(env, lambda obs, info: next(replay), 1)
    fresh_env = gym.make("recon/Wall-v0", overrides=NOISY)
    replay = iter(actions)
    fresh, *_ = fly(fresh_env, lambda obs, info: next(replay), 1)
    env.close()
    fresh_env.close()
    np.testing.assert_array_equal(again, states)
    np.testing.assert_array_equal(fresh, states)


@needs_gym
def test_unseeded_resets_follow_the_first_seed():
    """reset() without a seed draws the sensors' seed from np_random: the same sequence twice."""
    seeds = []
    for _ in range(2):
        env = gym.make("recon/Wall-v0", overrides=NOISY)
        env.reset(seed=5)
        seeds.append([env.reset()[1]["sensor_seed"] for _ in range(3)])
        env.close()
    assert seeds[0] == seeds[1] and len(set(seeds[0])) == 3


@needs_gym
def test_zeta_observation_is_the_nmpcs_layout():
    env_dict = gym.make("recon/Conglomerate-v0")
    env_zeta = gym.make("recon/Conglomerate-v0", observation="zeta")
    d = env_dict.reset(seed=0)[0]
    z = env_zeta.reset(seed=0)[0]
    layout = env_zeta.unwrapped.layout
    env_dict.close()
    env_zeta.close()
    assert z.shape == (12 + 4 + 5,)
    np.testing.assert_array_equal(z[layout.iota], d["state"])
    np.testing.assert_array_equal(z[layout.d], d["distances_m"])
    np.testing.assert_array_equal(z[layout.xi], d["heat"])


@needs_gym
def test_velocity_setpoints_are_tracked_and_zero_holds_the_position():
    env = gym.make("recon/Conglomerate-v0", action="velocity")
    try:
        obs, _ = env.reset(seed=0)
        start = obs["state"].copy()
        for _ in range(40):  # 2 s at rest
            obs, *_ = env.step(np.zeros(4))
        drift_m = np.linalg.norm(obs["state"][:3] - start[:3])
        vx = []
        for _ in range(60):  # 3 s at vx = 0.5 m/s
            obs, _, terminated, _, _ = env.step(np.array([0.5, 0.0, 0.0, 0.0]))
            assert not terminated
            vx.append(obs["state"][6])
    finally:
        env.close()
    assert drift_m < 1e-3
    assert np.mean(vx[-20:]) == pytest.approx(0.5, abs=0.05)  # the last second


@needs_gym
def test_render_is_a_headless_image_of_the_drone():
    env = gym.make("recon/Obstacle-v0", render_mode="rgb_array", render_width_px=160, render_height_px=120)
    try:
        env.reset(seed=0)
        before = env.render()
        x = env.unwrapped.simulation.plant.state()
        x[:2] += 2.0  # the drone 2 m away: the picture changes
        env.unwrapped.simulation.plant.reset(x)
        after = env.render()
    finally:
        env.close()
    assert before.shape == (120, 160, 3) and before.dtype == np.uint8
    assert np.count_nonzero(np.any(before != after, axis=2)) > 10
    quiet = gym.make("recon/Obstacle-v0")
    quiet.reset(seed=0)
    assert quiet.unwrapped.render() is None
    quiet.close()


@needs_gym
def test_step_before_reset_and_after_the_end_says_what_to_do():
    env = ReconEnv("wall", duration_s=0.1)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(4))
    env.reset(seed=0)
    hover = env.params.u_upper() * np.array([0.5, 0, 0, 0])
    _, _, _, _, first = env.step(hover)
    _, _, terminated, truncated, second = env.step(hover)
    assert truncated and not terminated
    # the same action array twice: the infos share nothing with it or with each other
    assert not np.shares_memory(first["u_cmd"], hover) and not np.shares_memory(first["u_cmd"], second["u_cmd"])
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(hover)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"4 finite numbers \[f_z"):
        env.step([1.0, 2.0])
    env.close()


EXAMPLES = Path(__file__).resolve().parent.parent / "docs" / "examples"


@needs_gym
@pytest.mark.slow
def test_the_examples_run_and_report_what_docs_gym_says(tmp_path):
    nmpc = subprocess.run(
        [sys.executable, str(EXAMPLES / "nmpc_policy.py"), "--duration", "2"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert nmpc.returncode == 0, nmpc.stderr
    gap = float(re.search(r"largest state difference: (\S+)", nmpc.stdout).group(1))
    assert gap <= 1e-9
    j_env, j_run = (float(v) for v in re.findall(r"time-averaged (?:summed heat )?J = (\S+)", nmpc.stdout))
    assert j_env == j_run
    frame = tmp_path / "last.png"
    rand = subprocess.run(
        [sys.executable, str(EXAMPLES / "random_policy.py"), "--episodes", "3", "--frame", str(frame)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert rand.returncode == 0, rand.stderr
    ends = re.findall(r"episode \d \(seed \d\): \d+ steps, .*, (terminated \(.*\)|truncated)", rand.stdout)
    assert len(ends) == 3 and all(e.startswith("terminated (") for e in ends)
    import matplotlib.image

    assert matplotlib.image.imread(frame).shape[:2] == (240, 320)


def test_env_logs_the_true_state_under_estimation_noise():
    """With [disturbances.estimation] noise the observation is noisy, but the environment's log
    (like `recon run`'s) holds the true state, and the disturbance arrays say by how much."""
    from sandbox.envs.recon_env import ReconEnv
    from sandbox.scenario import load_scenario

    sc = load_scenario("distributed", overrides={"disturbances.estimation.position_std_m": 0.05})
    env = ReconEnv(sc)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(5):
        env.step(0.1 * env.action_space.sample())
    data = env.run_data()
    err = data.extras["dist_observed_minus_true"]
    assert err.shape == data.state.shape == (5, 12)  # one row per step (the episode goes on)
    assert 0.01 < np.abs(err[:5, 0]).max() < 0.25  # the 5 cm noise is on the observation...
    assert abs(data.state[0, 0] - sc.start_xyz_m[0]) < 1e-9  # ...not on the logged start
    env.close()
