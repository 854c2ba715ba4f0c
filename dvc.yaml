# The CAML pipeline. Each stage: the code it runs and imports (deps), its whole params section(s),
# its outputs under data/<stage>/, its metrics (committed to git: cache false) and plots.
stages:
  simulate_pursuit:
    cmd: python -m stages.simulate.pursuit
    deps:
      - stages/simulate/pursuit.py
      - stages/simulate/scenarios.py
      - stages/simulate/dynamics.py
      - stages/params.py
      - stages/artifacts.py
    params:
      - simulate.pursuit
    outs:
      - data/simulate/pursuit_train.parquet
      - data/simulate/pursuit_test.parquet
    metrics:
      - metrics/simulate_pursuit.json:
          cache: false

  record_pursuit:
    cmd: python -m stages.record.pursuit
    deps:
      - data/simulate/pursuit_test.parquet
      - stages/record/pursuit.py
      - stages/record/rollout.py
      - stages/record/results.py
      - stages/simulate/baselines.py
      - stages/simulate/games.py
      - stages/simulate/tracker.py
      - stages/simulate/dynamics.py
      - stages/simulate/scenarios.py
      - stages/params.py
      - stages/artifacts.py
    params:
      - simulate.pursuit.game
      - record.pursuit
    outs:
      - data/record/pursuit_games.parquet
      - data/record/pursuit_steps.parquet
    metrics:
      - metrics/record_pursuit.json:
          cache: false
    plots:
      - plots/record_pursuit:
          cache: false

plots:
  - captures_by_target_speed:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/captures_by_target_speed.csv: [capturable, bearing, bearing_full_speed, intercept, pn]
  - cumulative_captures_by_target_speed:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/cumulative_captures_by_target_speed.csv: [capturable, bearing, bearing_full_speed, intercept, pn]
  - captures_by_initial_distance:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/captures_by_initial_distance.csv: [capturable, bearing, bearing_full_speed, intercept, pn]
  - cumulative_captures_by_initial_distance:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/cumulative_captures_by_initial_distance.csv: [capturable, bearing, bearing_full_speed, intercept, pn]
  - captures_by_initial_angle:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/captures_by_initial_angle.csv: [capturable, bearing, bearing_full_speed, intercept, pn]
  - cumulative_captures_by_initial_angle:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/cumulative_captures_by_initial_angle.csv: [capturable, bearing, bearing_full_speed, intercept, pn]
