# The paper's Table I at 200x200 (GPU scale). What the paper leaves open is chosen here:
# batch size, buffer, the target period (tau = 1 needs one) and how 5 env steps per iteration
# map onto batched envs (64 envs x 5 steps = 320 transitions, 64 gradient steps: 5 per step).

size: 200
coverage: 0.8
max_rounds: 2000
maze_bank: 1024

num_envs: 64
total_steps: 2_500_000   # 500k iterations x 5 env steps
env_steps_per_iter: 5
grad_steps_per_iter: 64
batch_size: 64
buffer_size: 262144
learning_starts: 10000

learning_rate: 1.0e-4
max_grad_norm: 10.0
gamma: 1.0
reward_scale: 1.0
huber_delta: 1.0
tau: 1.0
target_period: 1000
epsilon_start: 1.0
epsilon_end: 0.0
epsilon_decay_steps: 1_250_000   # 1 -> 0 over the first half of training (2.5e5 iterations)
explore_feasible: 0.0            # plain epsilon-greedy over all 25 clusters

features: [64, 64]
strides: [1, 2]
hidden: 0
conv: im2col

seed: 0
log_every: 50
checkpoint_every: 1000
