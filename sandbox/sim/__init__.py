"""The physical world: the PyBullet plant, its ray sensors and the true heat field."""
