"""Controllers, each behind one small interface: reset(scenario), act(observation) -> u."""
