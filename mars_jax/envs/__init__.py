"""The environments and what they are made of: state and configuration (``types``), the base,
swarm and exploration environments (``base``, ``swarm``, ``exploration``), the planners,
walking and rendez-vous, observations (``observations``, ``observation_kinds``), the reward
(``rewards``), the swarm rules' variants (``rule_variants``), teammates, the swarm metrics,
spaces, the registry (``make``), the swarm decision MDP, policies and rollouts.
"""
