"""The LQR baseline on the PyBullet plant: it holds hover and flies a 2 m waypoint step."""

from pathlib import Path

import numpy as np
import pytest

from sandbox.control.lqr import HoldPosition, WaypointTracker
from sandbox.loop import run
from sandbox.metrics import constraint_table
from sandbox.model.layout import POS, S, make_state
from sandbox.params import paper
from sandbox.scenario import POI, Scenario


def free_scenario(start=(3.0, 3.0, 2.0), yaw=0.0) -> Scenario:
    return Scenario(
        name="free",
        description="empty 10 x 10 m map",
        source=Path("test"),
        map_size_m=(10.0, 10.0),
        pois=(POI("P1", (7.0, 7.0)),),
        start_xyz_m=start,
        start_yaw_rad=yaw,
        floor_urdf=None,
        obstacles=(),
        params=paper(),
        duration_s=10.0,
    )


def test_holds_start_pose_for_10_s():
    """Knocked off hover at t = 0 (5 mm, 0.01 rad, 0.02 m/s, 0.05 rad/s), it recovers and holds.

    Left alone, that start drifts by more than 20 cm in 10 s: the feedback does the holding.
    """
    sc = free_scenario(yaw=0.6)
    x0 = make_state((3.005, 2.997, 2.003), (0.01, -0.01, 0.61), (0.02, -0.01, 0.01), (0.05, -0.05, 0.02))
    data = run(sc, HoldPosition(), duration_s=10.0, initial_state=x0)
    err = np.linalg.norm(data.state[:, POS] - np.asarray(sc.start_xyz_m), axis=1)
    assert err.max() < 0.02, f"drifted {err.max():.4f} m from the start pose"
    assert err[data.t_s >= 8.0].max() < 0.003
    assert np.abs(data.state[data.t_s >= 8.0, S.PSI] - 0.6).max() < 0.003


@pytest.mark.slow
def test_two_metre_step_ends_within_5_cm():
    sc = free_scenario()
    goal = np.array([5.0, 3.0, 2.0])
    data = run(sc, WaypointTracker(waypoints_m=[goal], loop=False), duration_s=10.0)
    final_err = np.linalg.norm(data.state[-1, POS] - goal)
    assert final_err < 0.05, f"ended {final_err:.4f} m from the waypoint"
    # and it flew there inside the paper's bounds (1% tolerance)
    failed = [row.name for row in constraint_table(data) if not row.holds and row.name not in ("xi",)]
    assert not failed, f"bounds broken: {failed}"
    assert data.saturated.sum() == 0
