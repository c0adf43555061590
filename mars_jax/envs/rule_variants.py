"""The readings of the paper's swarm rules that the paper leaves open (``EnvConfig.new_squares``,
``step_cost``, ``stop`` and ``EnvParams.comm_range``; docs/evaluation.md, "Readings of the swarm figures").

JAX-free, so that ``eval.py`` builds its flags from it without loading JAX.
"""

from __future__ import annotations

# Each reading's choices; the first is the default.
READINGS = {"new_squares": ("swarm", "own"), "step_cost": ("total", "makespan"), "stop": ("swarm", "own")}
# What teammates tell each other (``EnvConfig.sharing``, ``envs/teammates.py``); the first is the default.
SHARING = ("maps", "intents", "radio")
SHARING_HELP = (
    "what teammates tell each other: maps at rendez-vous (the default), maps and positions at rendez-vous "
    "(intents), or maps at rendez-vous and positions broadcast every turn at any range (radio)"
)
COMM_RANGE = 10.0  # the default rendez-vous range (cells)
DEFAULT_READINGS = {**{name: choices[0] for name, choices in READINGS.items()}, "comm_range": COMM_RANGE}
# What each reading means (eval.py's help); what a move earns in each: rewards.py.
READING_HELP = {
    "new_squares": "Eq. 1's new squares: new to the swarm map, or to the mover's own map",
    "step_cost": "Eq. 1's steps: every agent's own, or the growth of the swarm's makespan",
    "comm_range": "rendez-vous range in cells ('inf': unlimited)",
    "stop": "the maze ends at the swarm map's coverage, or when every agent's own map reaches it",
}
