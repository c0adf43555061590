"""Code that serves the tests and benchmarks, not the library: ``reference``, the same world
and environment in plain NumPy/Python (the tests' oracle and the benchmarks' baseline), and
``walks``, walks through the training MDP that visit many realistic states."""
