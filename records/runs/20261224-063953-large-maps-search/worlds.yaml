name: large-maps-search
model:
  architecture: generalist
  scripted_hint: true
  privileged_critic: true
init_checkpoint: runs/privileged-critic-lr1e-4/checkpoints/ckpt_0000104448.pt
critic_warmup_frames: 50000
lr: 0.0001
warm_start_lr: 0.0001
num_envs: 16
frames_per_batch: 1024
sub_batch_size: 1024
time_budget_s: 5000
torch_threads: 1
sim_threads: 1
eval_episodes: 100
eval_interval: 204800
validate_worlds: true
world_eval_episodes: 30
checkpoint_interval: 100000
keep_checkpoints: 40
worlds:
  - {map: records/generalist-maps/random-44x44-s1.txt, num_envs: 16}
  - {map: records/generalist-maps/random-52x52-s1.txt, num_envs: 16}
  - {map: records/generalist-maps/random-60x60-s1.txt, num_envs: 16}
  - {map: helsinki, num_envs: 16}
