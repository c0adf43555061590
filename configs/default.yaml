# The default run: `python train.py --num-envs 512` on a 2-core CPU in under 30 minutes.
# Trains at 50x50 (the size of the shipped model's quality bar). How it departs from the paper
# (configs/paper.yaml) and what each departure buys: docs/training.md.
# Every key is a field of mars_jax.learn.config.DQNConfig; override any of them as key=value.

# environment (the training MDP)
size: 50
coverage: 0.8            # a maze ends when 80% of its FREE cells are known (the paper)
max_rounds: 500          # decisions per maze before it is truncated (bootstrap)
stagger: true            # first mazes truncated at random points, so envs do not restart together
maze_bank: 1024          # training mazes, generated once from the seed (cheap auto-resets)
idle_reward: 0.0         # Eq. 1 as written (the mask below removes 0-step moves anyway)
charge_relocation: true  # a dead end's global walk is charged to the move that reached it; no free exit
observation: features    # 12 planner features per cluster (path length, frontier, unknown cells, ...)
action_mask: true        # act, explore and bootstrap among clusters whose goal is a frontier cell

# batching
num_envs: 512
total_steps: 2_400_000   # env transitions (iterations = total_steps / num_envs)
env_steps_per_iter: 1
grad_steps_per_iter: 4   # replay ratio 2 (4 x 256 samples per 512 transitions)
batch_size: 256
buffer_size: 262144
learning_starts: 8192

# learning
learning_rate: 3.0e-4
max_grad_norm: 10.0
gamma: 0.99
n_step: 5                # 5-step returns
bootstrap: argmax        # Double DQN
reward_scale: 0.1        # rewards enter the loss as 0.1 * (new_squares - steps)
huber_delta: 1.0
tau: 1.0                 # hard target copy ...
target_period: 500       # ... every 500 gradient steps
epsilon_start: 0.5       # random frontier clusters (the mask), 0.5 -> 0.02 over 800k transitions
epsilon_end: 0.02
epsilon_decay_steps: 800_000
explore_feasible: 0.0    # unused with the mask

# demonstrations: DQfD's large-margin loss toward the greedy local planner's cluster, kept on
demo_weight: 1.0
demo_weight_end: 1.0
demo_decay_steps: 0
demo_margin: 0.8

# network: cluster-aligned (one cell of a 5x5 grid per action), 12x cheaper than the paper's CNN
q_network: cluster
cluster_width: 32
cluster_layers: 2
dueling: true
layer_norm: true
# (the paper's CNN, for q_network: cnn with a map or distance observation)
features: [16, 32]
strides: [1, 2]
hidden: 0
conv: im2col

seed: 0
log_every: 20            # iterations per jitted chunk (one log row each)
checkpoint_every: 400    # iterations between checkpoints
eval_every: 200          # validate rl-1 on 32 held-out mazes; model/ keeps the best (model selection)
eval_episodes: 32
