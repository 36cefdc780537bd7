"""The farm worker process: takes tiles from the Redis queue, renders them with the engine
(``worker.engine``), shares each frame's learnt guide through Redis (``shared_frame_guide``)
and hands the results to the compositor."""
