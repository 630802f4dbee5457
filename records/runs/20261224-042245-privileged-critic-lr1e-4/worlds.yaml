name: privileged-ten-worlds
model:
  architecture: generalist
  scripted_hint: true
  privileged_critic: true
init_checkpoint: src/fireevac/data/policies/generalist.pt
critic_warmup_frames: 150000
lr: 0.0001
warm_start_lr: 0.0001
time_budget_s: 3000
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
