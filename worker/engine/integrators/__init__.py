"""Mitsuba integrators. Import only after ``worker.engine.mitsuba_env.init_mitsuba()`` has set the variant."""
