"""Mitsuba integrators. Import only after ``worker.mitsuba_env.init_mitsuba()`` has set the variant."""
