"""The X-frame mixer: allocation round trip, hover split, clipping and the saturation flag."""

import numpy as np
import pytest

from sandbox.model.layout import TAU, U, make_input
from sandbox.params import DroneParams
from sandbox.sim.mixer import N_ROTORS, Mixer

DRONE = DroneParams()
MIXER = Mixer(DRONE)


def test_hover_splits_weight_equally():
    f, saturated = MIXER.rotor_thrusts(make_input(DRONE.hover_thrust_n))
    np.testing.assert_allclose(f, np.full(N_ROTORS, DRONE.mass_kg * DRONE.gravity_m_s2 / 4), rtol=0, atol=1e-12)
    assert not saturated
    np.testing.assert_allclose(MIXER.wrench(f), make_input(DRONE.hover_thrust_n), rtol=0, atol=1e-12)


def test_allocation_matrix_by_hand():
    """Rotor 0 (front-left, +a, +a, CCW) alone: lifts the left side (+tau_phi) and the nose (-tau_theta)."""
    a, c_q = DRONE.arm_m / np.sqrt(2), DRONE.yaw_moment_per_thrust_m
    np.testing.assert_allclose(MIXER.wrench([1.0, 0, 0, 0]), [1.0, a, -a, -c_q], rtol=0, atol=1e-15)
    np.testing.assert_allclose(MIXER.allocation_inv @ MIXER.allocation, np.eye(4), rtol=0, atol=1e-12)


def test_round_trip_for_feasible_random_inputs():
    rng = np.random.default_rng(3)
    f_max = DRONE.rotor_max_n()
    checked = 0
    for _ in range(200):
        f_true = rng.uniform(0.05 * f_max, 0.95 * f_max, N_ROTORS)  # feasible by construction
        u = MIXER.wrench(f_true)
        f, saturated = MIXER.rotor_thrusts(u)
        assert not saturated
        np.testing.assert_allclose(f, f_true, rtol=0, atol=1e-12)
        np.testing.assert_allclose(MIXER.wrench(f), u, rtol=0, atol=1e-12)
        checked += 1
    assert checked == 200


def test_infeasible_thrust_is_clipped_and_reported():
    u_applied, saturated = MIXER.apply_limits(make_input(40.0))
    assert saturated
    assert u_applied[U.FZ] == pytest.approx(2 * DRONE.hover_thrust_n, abs=1e-12)
    np.testing.assert_allclose(u_applied[TAU], 0.0, atol=1e-12)


def test_negative_rotor_thrust_is_clipped_to_zero():
    """A large roll torque at low thrust asks two rotors to pull; they give 0 instead."""
    u = make_input(2.0, (0.5, 0.0, 0.0))
    f, saturated = MIXER.rotor_thrusts(u)
    assert saturated
    assert f.min() == 0.0 and f.max() <= DRONE.rotor_max_n()
    np.testing.assert_allclose(f, [f[0], f[0], 0.0, 0.0], atol=1e-12)  # rotors 2, 3 (right side) off
    assert not np.allclose(MIXER.wrench(f), u)


def test_zero_input_is_not_saturation():
    f, saturated = MIXER.rotor_thrusts(np.zeros(4))
    assert not saturated and np.all(f == 0.0)


def test_wrong_length_raises():
    with pytest.raises(ValueError, match="4 entries"):
        MIXER.rotor_thrusts([1.0, 2.0])
    with pytest.raises(ValueError, match="4 rotor thrusts"):
        MIXER.wrench([1.0])
