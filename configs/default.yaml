# The default run: `python train.py --num-envs 512` on a 2-core CPU in under 30 minutes.
# Trains at 50x50 (the size of the shipped model's quality bar); see the README for what it costs.
# Every key is a field of mars_jax.dqn.DQNConfig; override any of them as key=value.

# environment
size: 50
coverage: 0.8            # a maze ends when 80% of its FREE cells are known (the paper)
max_rounds: 500          # decisions per maze before it is truncated (bootstrap)
stagger: true            # first mazes truncated at random points, so envs do not restart together
maze_bank: 1024          # training mazes, generated once from the seed (cheap auto-resets)
idle_reward: 0.0         # a move of 0 steps earns 0 (SPEC's Eq. 1); -10 did worse (README, attempts 6-8)

# batching
num_envs: 512
total_steps: 1_100_000   # env transitions (iterations = total_steps / (num_envs * env_steps_per_iter))
env_steps_per_iter: 1
grad_steps_per_iter: 2
batch_size: 256
buffer_size: 131072
learning_starts: 8192

# learning
learning_rate: 1.0e-4
max_grad_norm: 10.0
gamma: 0.9
reward_scale: 0.1        # rewards enter the loss as 0.1 * (new_squares - steps); -10 -> -1
huber_delta: 1.0
tau: 1.0                 # hard target copy ...
target_period: 200       # ... every 200 gradient steps
epsilon_start: 1.0
epsilon_end: 0.1
epsilon_decay_steps: 500_000
explore_feasible: 0.5    # half the random actions are drawn among feasible clusters

# network: the paper's CNN (3x3 convs, strides 1 and 2, dense head), narrower for a CPU
features: [16, 32]
strides: [1, 2]
hidden: 0
conv: im2col             # im2col + matmul: 2-6x faster than XLA's conv on CPU (benchmarks/train_throughput.py)

seed: 0
log_every: 20            # iterations per jitted chunk (one log row each)
checkpoint_every: 400    # iterations between checkpoints
eval_every: 150          # validate rl-1 on 32 held-out mazes; model/ keeps the best (model selection)
eval_episodes: 32
