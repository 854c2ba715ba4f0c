# The CAML pipeline. Each stage: the code it runs and imports (deps), its whole params section(s),
# its outputs under data/<stage>/, its metrics (committed to git: cache false) and plots.
# Wall-clock timings (data/<stage>/*_timings.json) are written beside the outputs but are not outputs:
# they differ between identical runs, and identical runs must lock identical hashes.
# stages/params.py is not a dep: it is the schema of params.yaml, which lists every value, and
# DVC tracks each stage's params sections itself; listing it would rerun every stage on any edit.
stages:
  simulate_pursuit:
    cmd: python -m stages.simulate.pursuit
    deps:
      - stages/simulate/pursuit.py
      - stages/simulate/scenarios.py
      - stages/simulate/dynamics.py
      - stages/schemas.py
      - stages/artifacts.py
    params:
      - simulate.pursuit
    outs:
      - data/simulate/pursuit_train.parquet
      - data/simulate/pursuit_test.parquet
    metrics:
      - metrics/simulate_pursuit.json:
          cache: false

  # One stage for every (variant, seed) training: Ray packs the jobs onto the cores together
  # (stages/train/jobs.py; a cluster by RAY_ADDRESS), and they all depend on the one train.pursuit section.
  train_pursuit:
    cmd: python -m stages.train.pursuit
    deps:
      - data/simulate/pursuit_train.parquet
      - stages/train/pursuit.py
      - stages/train/ddpg.py
      - stages/train/jobs.py
      - stages/train/pursuit_policy.py
      - stages/simulate/play.py
      - stages/simulate/baselines.py
      - stages/simulate/render.py
      - stages/simulate/env.py
      - stages/simulate/games.py
      - stages/simulate/tracker.py
      - stages/simulate/dynamics.py
      - stages/simulate/scenarios.py
      - stages/schemas.py
      - stages/artifacts.py
    params:
      - simulate.pursuit.game
      - train.pursuit
    outs:
      - data/train/pursuit_full.zip
      - data/train/pursuit_no_covariance.zip
      - data/train/pursuit_no_uncertainty.zip
      - data/train/pursuit_residual.zip
      - data/train/pursuit_seeds
    metrics:
      - metrics/train_pursuit_full.json:
          cache: false
      - metrics/train_pursuit_no_covariance.json:
          cache: false
      - metrics/train_pursuit_no_uncertainty.json:
          cache: false
      - metrics/train_pursuit_residual.json:
          cache: false
    plots:
      - plots/train_pursuit/full:
          cache: false
      - plots/train_pursuit/no_covariance:
          cache: false
      - plots/train_pursuit/no_uncertainty:
          cache: false
      - plots/train_pursuit/residual:
          cache: false

  record_pursuit:
    cmd: python -m stages.record.pursuit
    deps:
      - data/simulate/pursuit_test.parquet
      - data/train/pursuit_full.zip
      - data/train/pursuit_no_covariance.zip
      - data/train/pursuit_no_uncertainty.zip
      - data/train/pursuit_residual.zip
      - data/train/pursuit_seeds
      - stages/record/pursuit.py
      - stages/record/activations.py
      - stages/hooks.py
      - stages/train/ddpg.py
      - stages/train/pursuit_policy.py
      - stages/simulate/play.py
      - stages/record/results.py
      - stages/simulate/baselines.py
      - stages/simulate/consistency.py
      - stages/simulate/env.py
      - stages/simulate/render.py
      - stages/simulate/games.py
      - stages/simulate/tracker.py
      - stages/simulate/dynamics.py
      - stages/simulate/scenarios.py
      - stages/schemas.py
      - stages/artifacts.py
    params:
      - simulate.pursuit.game
      - record.pursuit
    outs:
      - data/record/pursuit_games.parquet
      - data/record/pursuit_steps.parquet
      - data/record/pursuit_activations.parquet
      - data/record/pursuit_seed_games.parquet
    metrics:
      - metrics/record_pursuit.json:
          cache: false
    plots:
      - plots/record_pursuit:
          cache: false

  simulate_obstacles:
    cmd: python -m stages.simulate.obstacles
    deps:
      - stages/simulate/obstacles.py
      - stages/simulate/frames.py
      - stages/simulate/world.py
      - stages/simulate/camera.py
      - stages/simulate/lidar.py
      - stages/simulate/labels.py
      - stages/artifacts.py
    params:
      - simulate.obstacles
    outs:
      - data/simulate/obstacle_frames.parquet
    metrics:
      - metrics/simulate_obstacles.json:
          cache: false
    plots:
      - plots/obstacles_contact_sheet.png:
          cache: false

  train_obstacles:
    cmd: python -m stages.train.obstacles
    deps:
      - data/simulate/obstacle_frames.parquet
      - stages/train/obstacles.py
      - stages/train/classifier.py
      - stages/sampling.py
      - stages/hooks.py
      - stages/simulate/frames.py
      - stages/simulate/world.py
      - stages/simulate/camera.py
      - stages/simulate/lidar.py
      - stages/simulate/labels.py
      - stages/artifacts.py
    params:
      - train.obstacles
    outs:
      - data/train/obstacle_classifier.pt
    metrics:
      - metrics/train_obstacles.json:
          cache: false
      - dvclive/train_obstacles/metrics.json:
          cache: false
    plots:
      - dvclive/train_obstacles/plots:
          cache: false

  record_obstacles:
    cmd: python -m stages.record.obstacles
    deps:
      - data/simulate/obstacle_frames.parquet
      - data/train/obstacle_classifier.pt
      - stages/record/obstacles.py
      - stages/record/roles.py
      - stages/record/obstacle_inference.py
      - stages/record/obstacle_accuracy.py
      - stages/record/recording.py
      - stages/hooks.py
      - stages/train/classifier.py
      - stages/sampling.py
      - stages/simulate/frames.py
      - stages/simulate/world.py
      - stages/simulate/camera.py
      - stages/simulate/lidar.py
      - stages/simulate/labels.py
      - stages/artifacts.py
    params:
      - record.obstacles
      - train.obstacles
    outs:
      - data/record/obstacle_activations.parquet
    metrics:
      - metrics/record_obstacles.json:
          cache: false
    plots:
      - plots/obstacles_accuracy_by_property.csv:
          cache: false

  encode_obstacles:
    cmd: python -m stages.encode.obstacles
    deps:
      - data/simulate/obstacle_frames.parquet
      - data/record/obstacle_activations.parquet
      - data/train/obstacle_classifier.pt
      - stages/encode/obstacles.py
      - stages/encode/experience.py
      - stages/encode/encoder.py
      - stages/encode/image_words.py
      - stages/encode/topics.py
      - stages/encode/similarity.py
      - stages/encode/bank_index.py
      - stages/encode/familiarity.py
      - stages/encode/familiarity_report.py
      - stages/encode/baselines.py
      - stages/encode/ood_scores.py
      - stages/encode/parce.py
      - stages/encode/novelty.py
      - stages/encode/window.py
      - stages/encode/consistency.py
      - stages/encode/interpreter.py
      - stages/encode/bank.py
      - stages/encode/figures.py
      - stages/encode/npz.py
      - stages/record/recording.py
      - stages/hooks.py
      - stages/train/classifier.py
      - stages/sampling.py
      - stages/bootstrap.py
      - stages/simulate/frames.py
      - stages/simulate/world.py
      - stages/simulate/camera.py
      - stages/simulate/lidar.py
      - stages/simulate/labels.py
      - stages/artifacts.py
    params:
      - encode.obstacles
    outs:
      - data/encode/obstacle_topics.parquet
      - data/encode/obstacle_encoder.npz
      - data/encode/obstacle_memory_bank.parquet
      - data/encode/obstacle_familiarity.parquet
      - data/encode/obstacle_topic_labels.parquet
      - data/encode/obstacle_novelty.joblib
    metrics:
      - metrics/encode_obstacles.json:
          cache: false
    plots:
      - plots/encode_obstacles:
          cache: false

  cluster_obstacles:
    cmd: python -m stages.cluster.obstacles
    deps:
      - stages/cluster/obstacles/frames.py
      - data/record/obstacle_activations.parquet
      - data/simulate/obstacle_frames.parquet
      - data/encode/obstacle_memory_bank.parquet
      - stages/cluster/obstacles/__main__.py
      - stages/cluster/core.py
      - stages/cluster/strategies.py
      - stages/cluster/embedding.py
      - stages/cluster/figures.py
      - stages/encode/bank.py
      - stages/record/recording.py
      - stages/hooks.py
      - stages/train/classifier.py
      - stages/sampling.py
      - stages/simulate/camera.py
      - stages/simulate/frames.py
      - stages/simulate/world.py
      - stages/simulate/lidar.py
      - stages/simulate/labels.py
      - stages/artifacts.py
    params:
      - cluster.obstacles
    outs:
      - data/cluster/obstacle_strategies.parquet
      - data/cluster/obstacle_clusterer.joblib
      - data/cluster/obstacle_memory_bank.parquet
      - data/cluster/obstacle_gallery
    metrics:
      - metrics/cluster_obstacles.json:
          cache: false
    plots:
      - plots/cluster_obstacles:
          cache: false

  encode_index:
    cmd: python -m stages.encode.index
    deps:
      - data/cluster/obstacle_memory_bank.parquet
      - stages/encode/index.py
      - stages/encode/bank_index.py
      - stages/encode/similarity.py
      - stages/encode/bank.py
      - stages/record/recording.py
      - stages/simulate/frames.py
      - stages/simulate/camera.py
      - stages/simulate/world.py
      - stages/simulate/lidar.py
      - stages/simulate/labels.py
      - stages/artifacts.py
    outs:
      - data/encode/obstacle_bank_index.npz
    metrics:
      - metrics/encode_index.json:
          cache: false

  predict_obstacles:
    cmd: python -m stages.predict.obstacles
    deps:
      - stages/cluster/obstacles/frames.py
      - stages/predict/obstacles/analyzer.py
      - stages/predict/obstacles/failure.py
      - stages/predict/obstacles/inputs.py
      - stages/predict/obstacles/performance_predictor.py
      - stages/predict/obstacles/plots.py
      - stages/predict/obstacles/strategy.py
      - stages/timing.py
      - data/record/obstacle_activations.parquet
      - data/encode/obstacle_topics.parquet
      - data/encode/obstacle_familiarity.parquet
      - data/encode/obstacle_topic_labels.parquet
      - data/cluster/obstacle_strategies.parquet
      - data/cluster/obstacle_clusterer.joblib
      - data/cluster/obstacle_memory_bank.parquet
      - stages/predict/obstacles/__main__.py
      - stages/predict/obstacles/assess.py
      - stages/predict/models.py
      - stages/predict/obstacles/features.py
      - stages/predict/explain.py
      - stages/predict/evaluation.py
      - stages/predict/performance.py
      - stages/predict/calibration.py
      - stages/predict/risk.py
      - stages/predict/trust.py
      - stages/predict/confidnet.py
      - stages/predict/figures.py
      - stages/cluster/obstacles/__main__.py
      - stages/cluster/core.py
      - stages/cluster/strategies.py
      - stages/cluster/embedding.py
      - stages/cluster/figures.py
      - stages/encode/bank.py
      - stages/encode/interpreter.py
      - stages/record/recording.py
      - stages/hooks.py
      - stages/train/classifier.py
      - stages/sampling.py
      - stages/bootstrap.py
      - stages/simulate/camera.py
      - stages/simulate/frames.py
      - stages/simulate/world.py
      - stages/simulate/lidar.py
      - stages/simulate/labels.py
      - stages/artifacts.py
    params:
      - predict.obstacles
    outs:
      - data/predict/obstacle_assessments.parquet
      - data/predict/obstacle_shap.parquet
      - data/predict/obstacle_models
    metrics:
      - metrics/predict_obstacles.json:
          cache: false
    plots:
      - plots/predict_obstacles:
          cache: false

  cluster_pursuit:
    cmd: python -m stages.cluster.pursuit
    deps:
      - data/record/pursuit_activations.parquet
      - data/record/pursuit_games.parquet
      - data/record/pursuit_steps.parquet
      - stages/cluster/pursuit/__main__.py
      - stages/cluster/pursuit/io.py
      - stages/cluster/pursuit/analysis.py
      - stages/cluster/pursuit/descriptors.py
      - stages/cluster/pursuit/figures.py
      - stages/cluster/core.py
      - stages/cluster/behaviours.py
      - stages/cluster/embedding.py
      - stages/cluster/strategies.py
      - stages/cluster/commitment.py
      - stages/cluster/inputs_vs_behaviours.py
      - stages/cluster/figures.py
      - stages/train/pursuit_policy.py
      - stages/simulate/render.py
      - stages/simulate/games.py
      - stages/simulate/tracker.py
      - stages/simulate/dynamics.py
      - stages/schemas.py
      - stages/artifacts.py
    params:
      - cluster.pursuit
      - simulate.pursuit.game
      - train.pursuit.obs_transform
    outs:
      - data/cluster/pursuit_strategies.parquet
      - data/cluster/pursuit_commitment.parquet
      - data/cluster/pursuit_clusterer.joblib
      - data/cluster/pursuit_gallery
    metrics:
      - metrics/cluster_pursuit.json:
          cache: false
    plots:
      - plots/cluster_pursuit:
          cache: false

  predict_pursuit:
    cmd: python -m stages.predict.pursuit
    deps:
      - stages/predict/pursuit/outputs.py
      - stages/predict/pursuit/plays.py
      - stages/predict/pursuit/predictors.py
      - stages/timing.py
      - data/simulate/pursuit_train.parquet
      - data/simulate/pursuit_test.parquet
      - data/train/pursuit_full.zip
      - data/record/pursuit_games.parquet
      - data/cluster/pursuit_clusterer.joblib
      - data/cluster/pursuit_strategies.parquet
      - stages/predict/pursuit/__main__.py
      - stages/predict/models.py
      - stages/predict/pursuit/competency.py
      - stages/predict/pursuit/figures.py
      - stages/predict/pursuit/history.py
      - stages/encode/pursuit/tokens.py
      - stages/predict/risk.py
      - stages/predict/pursuit/supervisor.py
      - stages/cluster/behaviours.py
      - stages/cluster/commitment.py
      - stages/encode/npz.py
      - stages/encode/topics.py
      - stages/hooks.py
      - stages/record/activations.py
      - stages/schemas.py
      - stages/simulate/baselines.py
      - stages/simulate/dynamics.py
      - stages/simulate/env.py
      - stages/simulate/games.py
      - stages/simulate/play.py
      - stages/simulate/render.py
      - stages/simulate/scenarios.py
      - stages/simulate/tracker.py
      - stages/train/ddpg.py
      - stages/train/pursuit_policy.py
      # unpickling the clusterer imports these (not an import of the code above)
      - stages/cluster/strategies.py
      - stages/cluster/embedding.py
      - stages/artifacts.py
    params:
      - predict.pursuit
      - simulate.pursuit.game
      - train.pursuit
      - record.pursuit.distance_bins
      - record.pursuit.speed_bins
      - cluster.pursuit.behaviours
      - cluster.pursuit.commitment
    outs:
      - data/predict/pursuit_history.parquet
      - data/predict/pursuit_assessments.parquet
      - data/predict/pursuit_models
    metrics:
      - metrics/predict_pursuit.json:
          cache: false
    plots:
      - plots/predict_pursuit:
          cache: false

plots:
  - captures_by_target_speed:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/captures_by_target_speed.csv: [capturable, bearing, bearing_full_speed, intercept, pn, ddpg_full, ddpg_no_uncertainty, ddpg_residual]
  - cumulative_captures_by_target_speed:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/cumulative_captures_by_target_speed.csv: [capturable, bearing, bearing_full_speed, intercept, pn, ddpg_full, ddpg_no_uncertainty, ddpg_residual]
  - captures_by_initial_distance:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/captures_by_initial_distance.csv: [capturable, bearing, bearing_full_speed, intercept, pn, ddpg_full, ddpg_no_uncertainty, ddpg_residual]
  - cumulative_captures_by_initial_distance:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/cumulative_captures_by_initial_distance.csv: [capturable, bearing, bearing_full_speed, intercept, pn, ddpg_full, ddpg_no_uncertainty, ddpg_residual]
  - captures_by_initial_angle:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/captures_by_initial_angle.csv: [capturable, bearing, bearing_full_speed, intercept, pn, ddpg_full, ddpg_no_uncertainty, ddpg_residual]
  - cumulative_captures_by_initial_angle:
      template: linear
      x: bin_mid
      y:
        plots/record_pursuit/cumulative_captures_by_initial_angle.csv: [capturable, bearing, bearing_full_speed, intercept, pn, ddpg_full, ddpg_no_uncertainty, ddpg_residual]
  - dvclive/train_obstacles/plots/metrics:
      x: step
  - obstacles_accuracy_by_property:
      template: bar_horizontal
      x: accuracy
      y:
        plots/obstacles_accuracy_by_property.csv: group
  - plots/obstacles_contact_sheet.png
  - train_pursuit_validation_capture_rate:
      template: linear
      x: step
      y:
        plots/train_pursuit/full/plots/metrics/val_capture_rate.tsv: val_capture_rate
        plots/train_pursuit/no_uncertainty/plots/metrics/val_capture_rate.tsv: val_capture_rate
        plots/train_pursuit/residual/plots/metrics/val_capture_rate.tsv: val_capture_rate
  - train_pursuit_capture_rate_vs_wall_time:
      template: linear
      x: wall_min
      y:
        plots/train_pursuit/full/validation.csv: val_capture_rate
        plots/train_pursuit/no_uncertainty/validation.csv: val_capture_rate
        plots/train_pursuit/residual/validation.csv: val_capture_rate
  - encode_obstacles_consecutive_kl:
      template: linear
      x: order
      y:
        plots/encode_obstacles/consecutive_kl.csv: kl
  - encode_obstacles_familiarity_auroc:
      template: bar_horizontal
      x: auroc
      y:
        plots/encode_obstacles/familiarity_auroc.csv: score
  - cluster_obstacles_elbow:
      template: linear
      x: k
      y:
        plots/cluster_obstacles/elbow.csv: inertia
  - cluster_obstacles_embedding:
      template: scatter
      x: x
      y:
        plots/cluster_obstacles/embedding.csv: y
  - predict_obstacles_risk_coverage_test:
      template: linear
      x: coverage
      y:
        plots/predict_obstacles/risk_coverage_test.csv: risk
  - predict_obstacles_strategy_sensitivity_k:
      template: linear
      x: k
      y:
        plots/predict_obstacles/strategy_sensitivity_k.csv: [holdout_accuracy, majority_share]
  - cluster_pursuit_elbow:
      template: linear
      x: k
      y:
        plots/cluster_pursuit/elbow.csv: inertia
  - cluster_pursuit_outcome_entropy_by_k:
      template: linear
      x: k
      y:
        plots/cluster_pursuit/elbow.csv: outcome_entropy
  - cluster_pursuit_win_share_by_strategy:
      template: bar_horizontal
      x: share_win
      y:
        plots/cluster_pursuit/strategies.csv: strategy
  - cluster_pursuit_embedding_by_strategy:
      template: scatter
      x: x
      y:
        plots/cluster_pursuit/embedding.csv: y
  - cluster_pursuit_action_embedding:
      template: scatter
      x: action_x
      y:
        plots/cluster_pursuit/embedding.csv: action_y
