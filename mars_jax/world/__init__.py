"""The world: maze generation (``maze``), LiDAR (``lidar``), map cells and merging helpers
(``maps``), breadth-first path searches (``paths``, and ``lattice`` for perfect lattice mazes),
the bit packers (``packing``) and the searches' batching rules (``batching``). Imports only
``mars_jax.infra``.
"""
