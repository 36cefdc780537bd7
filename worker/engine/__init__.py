"""The render engine: a loaded scene that renders any tile of its frame with guided paths.

- ``tile_runner.FrameRenderer``: load once, render tile after tile; a tile is a plan
  (``tile_plan``), guided collect/render iterations (``tile_iterations``), its pixels
  (``tile_pixels``) and its per-region statistics (``region_stats``);
- ``frame_guide``: the frame's learning pass (the relay's world guide, learnt once per frame);
- ``integrators/pss_guided.py``: the guided kernel (Dr.Jit), traced in wavefronts by ``wavefront``;
- ``guiding/``: the guides' data structures (k-d trees, the world and light guides);
- the rest: seeds and regions (``sample_layout``), the schedule, pixel sums, the film's filter,
  adaptive guiding and sampling, AOVs, scene probes, the time-limit planner (``frame_budget``).

Nothing here knows about Redis or HTTP: the farm process (``worker.farm``) and the command line
drive it.
"""
