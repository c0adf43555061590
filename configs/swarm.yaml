# MARS-k learnt in the swarm: `python train.py --config configs/swarm.yaml`, k = 5 at
# 50x50, within 30 minutes on 2 CPU cores; ships checkpoints/swarm/. Every agent's decision is a
# transition of the one shared network (mars_jax/envs/swarm_mdp.py); its reward is the swarm's Eq. 1
# for its move (new squares to the swarm minus its own steps). What it observes and why, and how
# it compares: docs/training.md, "MARS-k trained in the swarm".
# Every key is a field of mars_jax.learn.config.DQNConfig; override any of them as key=value.

# the swarm
num_agents: 5
sharing: intents         # positions told at rendez-vous and passed on (coord-greedy-k's pick)
observation: team        # the 12 planner features + 4 teammate numbers per cluster

# environment
size: 50
coverage: 0.8
max_rounds: 200          # rounds per maze before it is truncated (greedy-5 needs about 40)
stagger: true
maze_bank: 1024
action_mask: true

# batching: 64 mazes x 5 agents = 320 transitions a round
num_envs: 64
total_steps: 480_000   # 1,500 rounds of 64 mazes x 5 agents
env_steps_per_iter: 1
grad_steps_per_iter: 2
batch_size: 256
buffer_size: 131072
learning_starts: 8192

# learning
learning_rate: 3.0e-4
max_grad_norm: 10.0
gamma: 0.99
n_step: 5
bootstrap: argmax
reward_scale: 0.1
huber_delta: 1.0
tau: 1.0
target_period: 500
epsilon_start: 0.3
epsilon_end: 0.02
epsilon_decay_steps: 200_000
explore_feasible: 0.0

# demonstrations: DQfD's large-margin loss toward coord-greedy-k's cluster
demo_policy: coordinated
demo_weight: 1.0
demo_weight_end: 1.0
demo_decay_steps: 0
demo_margin: 0.8

# network (the default model's cluster network, on 16 numbers per cluster)
q_network: cluster
cluster_width: 32
cluster_layers: 2
dueling: true
layer_norm: true

seed: 0
log_every: 20
checkpoint_every: 250
eval_every: 250          # validate MARS-5 against greedy-5 on 32 held-out mazes; model/ keeps the best
eval_episodes: 32
