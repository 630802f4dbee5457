name: pinned-camera-residual1
seed: 1
total_frames: 10000000
time_budget_s: 5700.0
recipe: fast
num_envs: 64
map: default
scenario: default
sim: {}
worlds:
- num_envs: 8
  sim:
    rescuers:
    - hlr
    - llr
    - llr
    n_evacuees: 4
- num_envs: 8
  sim:
    rescuers:
    - hlr
    - llr
    - llr
    - llr
    - llr
    n_evacuees: 16
- map: records/generalist-maps/random-16x16-s1.txt
  num_envs: 8
- map: records/generalist-maps/random-24x24-s1.txt
  num_envs: 8
  sim:
    rescuers:
    - hlr
    - llr
    - llr
    n_evacuees: 2
- map: records/generalist-maps/random-32x32-s1.txt
  num_envs: 8
  sim:
    rescuers:
    - hlr
    - llr
    - llr
    n_evacuees: 4
- map: records/generalist-maps/random-44x44-s1.txt
  num_envs: 8
- map: records/generalist-maps/random-52x52-s1.txt
  num_envs: 8
  sim:
    rescuers:
    - hlr
    - llr
    - llr
    - llr
    n_evacuees: 8
- map: records/generalist-maps/random-60x60-s1.txt
  num_envs: 8
- map: helsinki
  num_envs: 8
frames_per_batch: 4096
sub_batch_size: 2048
seq_len: 32
num_epochs: 4
gamma: 0.99
gae_lambda: 0.95
clip_epsilon: 0.2
critic_coef: 0.5
loss_critic_type: smooth_l1
entropy_coef: 0.005
residual_coef: 1.0
entropy_estimate: normal
lr: 0.0001
lr_schedule: constant
adam_betas:
- 0.9
- 0.99
adam_eps: 1.0e-08
weight_decay: 0.0
max_grad_norm: 1.0
normalize_advantage: true
target_kl: null
noise_anneal_start: 0.5
noise_anneal_from: 1.0
noise_anneal_to: 0.1
recompute_advantage: true
reward_scale: 0.1
value_norm: true
value_norm_beta: 0.995
model:
  previous_action: true
  relative_features: true
  terrain_channels: false
  cnn_channels:
  - 8
  cnn_kernels:
  - 5
  cnn_strides:
  - 5
  cnn_out: 64
  vector_hidden: 64
  lstm_hidden: 64
  lstm_layers: 1
  skip_connection: true
  head_hidden: 64
  loc_bound: 5.0
  scale_min: 0.001
  scale_max: 0.11261005112802178
  centre_actions: false
  init_scale: 0.1
  memory: true
  teammate_age: false
  memory_horizon: 50.0
  memory_spread: 0.5
  architecture: generalist
  crop_size: 11
  global_pool: 8
  offset_scale: 16.0
  attention_heads: 4
  scripted_hint: true
  privileged_critic: true
  hint_eps: 0.001
  pinned_actions:
  - llr.psi
warm_start: none
imitation:
  frames: 100000
  num_envs: 64
  seed: 0
  seed_offset: 10000000
  epochs: 15
  batch_frames: 1024
  lr: 0.001
  lr_final: 0.0001
  max_grad_norm: 1.0
  action_margin: 0.001
  logprob_coef: 0.2
  mse_coef: 1.0
  critic_coef: 0.5
  gamma: 0.99
  reward_scale: 0.1
  dagger_rounds: 8
  dagger_frames: 50000
  dagger_epochs: 5
  dagger_beta: 0.0
  dagger_deterministic: false
  map: default
  scenario: default
  torch_threads: 1
  log_every: 0
  verbose: false
warm_start_lr: 0.0001
critic_warmup_frames: 0
init_checkpoint: /work/runs/s5/cand/residual10-final-1602k.pt
eval_interval: 204800
eval_episodes: 100
eval_seed: 1000000
select_best: true
validate_worlds: true
world_eval_episodes: 30
checkpoint_interval: 100000
keep_checkpoints: 40
torch_threads: 1
sim_threads: 1
collector: local
num_collectors: 2
ray_address: null
runs_dir: runs
progress: false
