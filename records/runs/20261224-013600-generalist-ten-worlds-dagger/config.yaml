name: generalist-long
model:
  architecture: generalist
num_envs: 32
torch_threads: 1
frames_per_batch: 4096
eval_interval: 106496
eval_episodes: 100
checkpoint_interval: 53248
progress: true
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
