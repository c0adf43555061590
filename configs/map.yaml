# The map-only learner: the paper's setting, a network that sees only the 45x45 map window
# (cell codes and the agent's cell; no planner numbers, no distance channel), trained as the
# default is. `python train.py --config configs/map.yaml`: 10-20 min on 2 CPU cores; its seed 0 is
# checkpoints/map/. What it keeps of the paper and what
# it changes: docs/training.md, "The map-only learner".
# Every key is a field of mars_jax.learn.config.DQNConfig; override any of them as key=value.

# environment (the training MDP): the default's
size: 50
coverage: 0.8
max_rounds: 500
stagger: true
maze_bank: 1024
idle_reward: 0.0
charge_relocation: true
observation: map         # the paper's: the window's cell codes, nothing computed by the planner
action_mask: true        # the env's mask (not the network's): clusters whose goal is a frontier cell

# batching: one gradient step an iteration (a wavefront step costs about 20x a cluster one);
# 128 envs, 1 step of 256 samples per 128 transitions (the default's replay ratio of 2).
# 2,000 iterations at 0.27-0.55 s each on 2 cores (the machine varies), with the validations: 10-20 min.
num_envs: 128
total_steps: 256_000
env_steps_per_iter: 1
grad_steps_per_iter: 1
batch_size: 256
buffer_size: 262144
learning_starts: 8192

# learning
learning_rate: 3.0e-2    # the wavefront's few weights need larger steps (map_probe.py's best was 0.1)
learning_rate_end: 3.0e-3  # falling linearly to a tenth (one seed: no gain beyond the noise, docs/training.md)
lr_decay_steps: 240_000
max_grad_norm: 10.0
gamma: 0.99
n_step: 5
bootstrap: argmax
reward_scale: 0.1
huber_delta: 1.0
tau: 1.0
target_period: 500
epsilon_start: 0.5
epsilon_end: 0.02
epsilon_decay_steps: 128_000
explore_feasible: 0.0

# demonstrations toward the greedy local planner's cluster, as the default, but 10x the TD loss
# at first (a DQfD-like start from the demonstrator: the margin loss sets the ranking before the
# TD targets mean much), down to 3x over the first 192k transitions (at the default's 1x the TD
# loss drew the policy away from greedy's choices and its validation fell)
demo_weight: 10.0
demo_weight_end: 3.0
demo_decay_steps: 192_000
demo_margin: 0.8

# network: a value iteration over the map from the agent's cell (networks.WavefrontQNetwork)
q_network: wavefront
wavefront_iterations: 32  # paths up to 32 steps: greedy's goal lies within them in 98.6% of decisions (map_probe.py)
wavefront_hidden: 8
# the gate and the frontier score also read the cell's own code, linearly, and the gate's weights
# on it start open on FREE cells and shut on the others (+4 / -4 logits): without that start about
# half the seeds never learnt to shut the walls and stayed below the constant policy
wavefront_code_skip: true
wavefront_gate_prior: 4.0
# a cluster's Q-value is a soft max (logsumexp at temperature 1) over its cells' scores, so that
# every cell, the frontier cells among them, gets some of the gradient, not only the best one
wavefront_pool_temperature: 1.0

seed: 0
log_every: 20
checkpoint_every: 400
eval_every: 400
eval_episodes: 128  # fixed validation mazes: 32 gave a flat curve about 0.03 of noise
