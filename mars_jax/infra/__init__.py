"""What runs around the library: command-line errors (``cli``), multi-process runs
(``distributed``), device sharding (``sharding``) and the machine a run is on (``machine``).
Imports nothing else of the package.
"""
