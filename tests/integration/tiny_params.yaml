# Tiny params for the pursuit stages (simulate_pursuit, record_pursuit), deep-merged over params.yaml by
# tests/integration/test_pipeline.py together with every tiny_params_*.yaml beside this file.
simulate:
  pursuit:
    seed: 12345
    n_train: 20
    n_test: 60
    game:
      max_steps: 100

record:
  pursuit:
    batch_size: 25          # 60 test games: three batches, so batching is exercised
    save_steps: true
    baselines:
      policies: [bearing, bearing_full_speed, intercept, pn]
      pn_gain: 3.0
    ddpg_batch_size: 60
    gallery_wins: 2
    seed_variants: [full]                       # over two seeds (train.pursuit below)
    seed_differences: [full_minus_intercept]

# record_pursuit plays the trained DDPG variants too, so the pursuit e2e test trains them: a few hundred
# steps, just enough to produce the models. A tiny_params_*.yaml of the train stage overrides these.
train:
  pursuit:
    total_timesteps: 300
    learning_starts: 100
    buffer_size: 2000
    n_envs: 1
    eval_every: 150
    eval_games: 5
    select_games: 5
    extra_seeds: [4]          # one extra seed of one variant: the over-seeds table and the Ray jobs, small
    seed_variants: [full]
