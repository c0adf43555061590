"""The world: its families (``worlds``: mazes ``maze``, floor plans ``rooms``, caves ``caves``,
the user's maps ``bank``; their settings ``settings``, connected regions ``regions``), LiDAR
(``lidar``), map cells and merging helpers (``maps``), breadth-first path searches (``paths``,
and ``lattice`` for perfect lattice mazes), the bit packers (``packing``) and the searches'
batching rules (``batching``). Imports only ``mars_jax.infra``.
"""
