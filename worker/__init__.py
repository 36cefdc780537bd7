"""pssfarm's Mitsuba worker: guiding trees, the guided integrator and the tile runner."""
