name: hint-ten-worlds
model:
  architecture: generalist
  scripted_hint: true
  init_scale: 0.1
lr: 0.0001
time_budget_s: 1500
torch_threads: 1
sim_threads: 1
eval_episodes: 100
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
