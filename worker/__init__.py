"""The Mitsuba worker: the render engine (``worker.engine``) and the farm process around it (``worker.farm``)."""
