"""The learner: the Double DQN trainer (``dqn``), its configuration (``config``), the Q-networks
(``networks``), the replay buffer (``replay``) and checkpoints (``checkpoint``).
"""
