name: pinned-camera-residual03
model:
  architecture: generalist
  scripted_hint: true
  privileged_critic: true
  pinned_actions: [llr.psi]
init_checkpoint: runs/residual-prior-coef10/checkpoints/ckpt_0001601536.pt
critic_warmup_frames: 0
value_norm: true
entropy_estimate: normal
residual_coef: 0.3
eval_interval: 204800
validate_worlds: true
world_eval_episodes: 30
lr: 0.0001
warm_start_lr: 0.0001
time_budget_s: 5700
torch_threads: 1
sim_threads: 1
eval_episodes: 100
checkpoint_interval: 100000
keep_checkpoints: 40
worlds:
  - {num_envs: 8, sim: {rescuers: [hlr, llr, llr], n_evacuees: 4}}
  - {num_envs: 8, sim: {rescuers: [hlr, llr, llr, llr, llr], n_evacuees: 16}}
  - {map: records/generalist-maps/random-16x16-s1.txt, num_envs: 8}
  - {map: records/generalist-maps/random-24x24-s1.txt, num_envs: 8, sim: {rescuers: [hlr, llr, llr], n_evacuees: 2}}
  - {map: records/generalist-maps/random-32x32-s1.txt, num_envs: 8, sim: {rescuers: [hlr, llr, llr], n_evacuees: 4}}
  - {map: records/generalist-maps/random-44x44-s1.txt, num_envs: 8}
  - {map: records/generalist-maps/random-52x52-s1.txt, num_envs: 8, sim: {rescuers: [hlr, llr, llr, llr], n_evacuees: 8}}
  - {map: records/generalist-maps/random-60x60-s1.txt, num_envs: 8}
  - {map: helsinki, num_envs: 8}
