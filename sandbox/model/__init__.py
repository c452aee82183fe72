"""The maths of the paper, written once: CasADi-first, with NumPy callables.

- layout.py: named state and input layouts (no magic indices anywhere else);
- quadrotor.py: equation (1), hover, linearisation, discretisation;
- heat.py: equations (5)-(7), the sigma law and the rate factor;
- distance.py: equation (4), the ray-distance dynamics.
"""
