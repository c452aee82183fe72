"""recon-sandbox: model predictive control of a reconnaissance quadrotor, on a PyBullet plant.

The data path is the layout of the package:

    scenario.py (TOML -> frozen dataclasses) -> sim/ (PyBullet plant, ray sensors, true heat)
    -> control/ (controllers: reset(scenario), act(observation) -> u) -> loop.py -> log.py
    -> plots/ (figures read from logs)

The maths lives once, in model/: the quadrotor of equation (1), the heat of equations (5)-(7),
and the distance dynamics of equation (4).
"""

__version__ = "0.1.0"
