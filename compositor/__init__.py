"""The compositor: assembles a frame's tiles into its OpenEXR image and statistics.

- ``assembly``: tiles -> the frame (film-filter sums added across tile margins), its EXR,
  preview and per-frame statistics (used by the farm's compositor and ``pssfarm render`` alike,
  so a local frame is bit-identical to the farm's);
- ``service``: the farm's compositor process (takes finished tiles from Redis);
- ``frame_stats``, ``frame_maps``: the per-tile and per-region statistics and the maps the API
  serves; ``denoise``: the optional Open Image Denoise layer.
"""
