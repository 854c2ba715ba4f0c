# Default params: what `dvc repro` runs. Every number of the pipeline lives here, loaded into the
# frozen dataclasses of stages/params.py (unknown keys and bad values fail at once, by name).
# Write floats with a dot and an exponent sign (1.0e-3): PyYAML reads bare 1e-3 as a string.

simulate:
  pursuit:
    seed: 20240501
    n_train: 30000
    n_test: 5000
    pursuer_initial_speed_low: 0.0
    pursuer_initial_speed_high: 2.0
    game:
      dt: 1.0
      max_steps: 500
      turn_rate_deg: 30.0
      max_accel: 4.0
      pursuer_max_speed: 2.0
      target_max_speed: 8.0
      capture_radius: 50.0
      max_separation: 1200.0
      arena_size: 1200.0
      azimuth_noise_deg: 3.0
      range_noise: 50.0
      target_process_noise: 1.0e-10
      pursuer_pos_sigma: 10.0
      pursuer_vel_sigma: 0.1
      track_velocity_sigma: 3.27   # the scenarios' own spread per axis: U(0, 8) m/s at a uniform heading, 8/√6
      measurement_covariance_at: predicted
      line_of_sight_from: propagated   # not this step's self-estimate, whose error is also in z
      unbiased_conversion: true
      reward: seed
      shaping_gamma: 0.99
      capture_bonus: 1500.0
      loss_penalty: 1500.0

  # The obstacle world (Chapter 4, DESIGN.md §4). 128 px frames: the AlexNet shape trains at about
  # 170 frames/s on 2 cores at this size (the seed's 800 px would cost ~40x more per frame).
  obstacles:
    seed: 7
    image_size: 128
    fovy_deg: 60.0
    camera_height: 0.6
    steps_per_path: 20
    step_length: 0.6
    start_distance_min: 3.0
    start_distance_max: 16.0
    aim_jitter_deg: 25.0
    heading_noise_deg: 3.0
    clearance: 1.0
    fault_modes: [ground, sky, tilted, black, smeared]   # each world's fault_paths_per_mode paths of every mode
    sheet_samples: 3
    property_mix:
      day: 1.0
      dusk: 1.0
      night: 1.0
      rain: 1.0
      snow: 1.0
      lava_ground: 1.0
      sand_ground: 1.0
      red_objects: 1.0
      sensor_noise: 1.0
      corrupted: 1.0
    lidar:
      n_rays: 121
      height: 0.4
      max_range: 30.0
      blocked_distance: 6.0
    labels:
      near_range: 10.0
      side_bearing_deg: 10.0
      clear_range: 10.0
      dark_luminance: 0.2
      shadow_range: 10.0
      shadow_cos: 0.05
      building_close_range: 10.0
      barrier_range: 8.0
      very_close_range: 3.0
      close_range: 8.0
      smooth_range: 10.0
    effects:
      noise_sigma: 0.08
      rain_streaks: 90
      snow_flakes: 160
      fog_start: 4.0
      fog_end: 35.0
      jpeg_quality: 8
      corrupt_blocks: 4
      haze_strength: 0.35
    # fault_paths_per_mode: extra fault paths per mode, driven after the n_paths healthy ones.
    train:
      n_paths: 600
      n_obstacles: 70
      arena_size: 90.0
      min_gap: 3.0
      kinds: [building, jersey_barrier, wall, red_smooth]
      ground: grass
      fault_paths_per_mode: 44
      condition: none
      condition_share: 1.0
    # The test world meets what the train world never shows (issue 8's shift): only kinds absent from
    # train (thin, reflective, oddly coloured, moving-looking, organic), asphalt instead of grass, and a
    # denser layout. Chosen by the trained classifier's accuracy on candidate worlds (held-out
    # train-world paths 90.9 %; this world ~73 % on a 2,000-frame draw, no image degraded for it).
    test:
      n_paths: 200
      n_obstacles: 90
      arena_size: 70.0
      min_gap: 2.0
      kinds: [pole, tree, cone, fence, mirror_panel, crate, vehicle]
      ground: asphalt
      fault_paths_per_mode: 10
      condition: none
      condition_share: 1.0
    # The shift world: a validation shift, used later only to choose defaults, never reported. Kinds
    # absent from both other worlds, a dirt ground and a warm haze over every frame (effects.haze_strength).
    # The validation shift (choose only, never reported): kinds neither other world has, on the
    # train world's ground, and a haze beyond the ten properties on half of each property's paths,
    # so it holds both kinds of shift apart: new objects alone, and new objects under a new condition.
    shift:
      n_paths: 100
      n_obstacles: 70
      arena_size: 80.0
      min_gap: 3.0
      kinds: [boulder, pillar, barrel]
      ground: grass
      fault_paths_per_mode: 0
      condition: haze
      condition_share: 0.5

train:
  # DDPG pursuit policy (Table 8): every variant (full, no_covariance, no_uncertainty, residual) on `seed`
  # (the named agents the later stages read), the seed_variants on extra_seeds too (record_pursuit's
  # over-seeds table); the jobs run as Ray tasks (stages/train/jobs.py).
  pursuit:
    seed: 3
    extra_seeds: [4, 5, 6, 7]
    seed_variants: [full, no_covariance, residual]
    # the residual variant: a guidance law's command plus a bounded, zero-initialised correction.
    # Chosen on the selection set (plots/train_pursuit/levers.csv, variant residual): bound 0.25, a 20k
    # critic burn-in and lr 3e-4 were no better; keep_law lets keep_best keep the law itself.
    # The law: robust_intercept, which beats intercept on every train-stream set (no test game;
    # plots/checks/pursuit_information.csv: validation +0.010, selection +0.002, the 28,000 train games
    # +0.0069 [+0.0059, +0.0080] capture share); the lever rows above were run on intercept.
    residual:
      law: robust_intercept
      bound: 0.5
      init_scale: 0.0
      keep_law: true
      critic_burn_in: 0
    # 60k, half the earlier budget: with the curriculum (over 60k) and constant noise and learning
    # rate, a training's first 60k steps do not depend on its length, and keep-best's validation
    # peak came by 60k in every run on these defaults (levers.csv round 4 and the five seeds
    # below, plots/train_pursuit/*/seeds.csv): the same models in half the time.
    total_timesteps: 60000
    learning_starts: 10000
    warmup_policy: random
    buffer_size: 1000000
    batch_size: 64
    gamma: 0.99
    n_steps: 5
    tau: 0.01
    learning_rate: 1.0e-3
    learning_rate_final: 0.0
    hidden: [400, 300]
    batch_norm: true
    obs_transform: egocentric
    reward: closing
    reward_scale: 1.0e-3
    capture_bonus: 1500.0
    loss_penalty: 0.0
    noise: gaussian
    noise_sigma: 0.2
    noise_sigma_final_share: 1.0   # constant noise (0.25: the decay lever, plots/train_pursuit/levers.csv)
    curriculum_steps: 60000        # curriculum on target speed, chosen on the selection set over 3 seeds (levers.csv)
    curriculum_start_speed: 2.0
    n_envs: 4
    train_freq: 1
    gradient_steps: 1
    eval_every: 10000
    eval_games: 1000
    select_games: 1000
    keep_best: true
    torch_threads: 1
    twin_critics: false
    policy_delay: 1
    target_policy_noise: 0.0
    target_noise_clip: 0.5

  obstacles:
    seed: 11
    epochs: 8
    max_steps: 0
    batch_size: 64
    lr: 2.0e-4
    weight_decay: 1.0e-4
    dropout: 0.5
    channels: [64, 192, 384, 256, 256]
    hidden: 4096
    val_fraction: 0.2     # of each property's healthy paths: calibrate + holdout (stages.record.roles)
    flip: true
    eval_batch_size: 256
    threads: 2

record:
  pursuit:
    batch_size: 5000
    save_steps: true
    baselines:
      # intercept_radius: the intercept aim solved with the capture radius; robust_intercept: that aim
      # hedged over the Kalman estimate's sigma points (stages/simulate/baselines.py; issue 23)
      policies: [bearing, bearing_full_speed, intercept, pn, intercept_radius, robust_intercept]
      pn_gain: 3.0
      capture_margin: 0.9
      sigma_kappa: 1.0
    speed_bins: [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    distance_bins: [0.0, 200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0]
    angle_bins: 12
    ddpg_variants: [full, no_covariance, no_uncertainty, residual]
    activations_variant: full
    ddpg_batch_size: 1000
    gallery_wins: 17
    # test captures over every training seed (train.pursuit.seed + extra_seeds), 95 % bootstrap intervals
    seed_variants: [full, no_covariance, residual]
    seed_differences: [full_minus_no_covariance, residual_minus_intercept, residual_minus_robust_intercept]
    bootstrap: 2000
    bootstrap_seed: 0
    confidence: 0.95
  obstacles:
    batch_size: 256
    activation_dtype: float16
    threads: 2
    # the roles (stages/record/roles.py), drawn once here for every later stage
    seed: 0
    calibrate_fraction: 0.5
    report_only_fault_modes: [smeared]

# The experience encoder (Chapter 4 §2-3, DESIGN.md §6): ORB (+ colour) words -> HDP topics, the
# memory bank of train-world experiences and environment similarity (Eq. 21).
encode:
  obstacles:
    seed: 0
    threads: 2
    words:
      grid_rows: 3
      grid_cols: 3
      n_words: 128
      colour_words: 16
      colour_blocks: 12
      max_keypoints: 400
      patch_size: 15
      fast_threshold: 10
      n_levels: 4
      max_fit_descriptors: 200000
      fit_frames: 3000
    topics:
      library: tomotopy
      documents: cell
      gamma: 1.0
      alpha: 3.0
      eta: 0.01
      initial_k: 10
      iterations: 300
      infer_iterations: 50
      min_topic_share: 0.01
      max_docs: 4000
    similarity:
      eps: 1.0e-3
      kl_threshold: 0.0
      threshold_quantiles: [0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1]
      min_coverage: 0.9
      kth: 50
      sparse_floor: 3.0e-3
    familiarity:
      knn_k: 50
      keep_knn: false          # true: the novelty model keeps the deep-KNN fit (~100 MB) for a predictor on topics_p_blocked_knn
      mahalanobis_components: 0
      max_fit_rows: 6000
      parce_fit_frames: 4000
      parce_epochs: 8
      parce_max_seconds: 900.0
    # the familiarity score (stages/encode/novelty.py): channels fitted on fit frames, p-values on
    # calibrate, channels and rule chosen on calibrate vs the shift world and the calibrate faults
    novelty:
      # colour_pairs and colour_texture are candidates too (stages/encode/novelty.py), not in the default
      # list: given them, the choose roles picked colour_texture, and the report roles did worse (see
      # "Two texture channels, tried" in docs/results/obstacle_world_and_encoder.md)
      channels: [layout_kl, image_stats, image_stats_fine, image_stats_local, photometric, word_distance, topic_fit,
                 reconstruction, cnn_mahalanobis, colour_rarity]
      select: true
      combine: auto
      # the two residuals' components, from `python -m scripts.image_stats_components` on the choose roles
      # (plots/choices/image_stats_components.csv): the faults and the new condition peak near
      # 150 components (0.992 / 0.998 against calibrate; 50: 0.981 / 0.996), the new objects keep
      # rising with more (0.44 at 50, 0.79 at 500)
      image_stats_components: 150
      image_stats_fine_components: 500
      grid_rows: 3
      grid_cols: 3
      far_quantile: 0.99
      colour_bins: [45, 16, 16]    # H, S, V bins the colour-rarity channel counts pixel colours on
      colour_quantile: 0.999
      coarse_colour_bins: [18, 4, 4]   # H, S, V bins of the colour-pair and colour-texture channels
      texture_margin: 4                # grey levels a neighbour must be brighter to set its texture bit
      max_fit_rows: 4000
      # reference regions (stages/encode/novelty.py): a channel's score in units of its region's calibrate
      # spread, so a frame is judged against frames that look like it (a snowy frame against snowy ones);
      # the choose roles pick the count (1 = one pooled reference, the earlier score)
      reference_regions: [1, 2, 3, 4, 5, 6, 8, 10]
      region_components: 50
      min_region_frames: 30
      choose_folds: 5          # the choice scores each calibrate path against a reference without it
      min_gain: 1.0e-3
      false_alarm: 0.05
      windows: [1, 5, 10, 20]
      online_window: 10
      window_aggregate: auto   # mean or KS over the window: chosen on the choose roles at online_window frames
      bootstrap: 1000       # paired path-bootstrap resamples: ours minus each baseline, with an interval
    interpreter:
      n_sigma: 2.0
      min_support: 20
      min_lift: 1.5
      top_labels: 3
    consistency:
      pairs_per_cell: 400
      example_paths: 2

cluster:
  obstacles:
    seed: 0
    fit_rows: 6000
    embedding:
      pca_components: 50
      n_neighbors: 50
      min_dist: 0.1
      n_components: 2
      n_epochs: 200
    k:
      k_min: 2
      k_max: 20
      elbow_tolerance: 0.8
      homogeneity_tolerance: 0.01
      force_k: 0
      n_init: 3
      max_iter: 100
    knn_neighbors: 15
    cv_folds: 5
    gallery_per_strategy: 16
    label_min_lift: 1.2
  pursuit:
    seed: 0
    policy: ddpg_full
    behaviours:
      method: resample
      length: 25
    embedding:
      pca_components: 50
      n_neighbors: 100
      min_dist: 0.1
      n_components: 2
      n_epochs: 200
    k:
      k_min: 2
      k_max: 20
      elbow_tolerance: 0.8
      homogeneity_tolerance: 0.01
      force_k: 0
      n_init: 3
      max_iter: 100
    commitment:
      horizon_step: 20
      signed_channels: [700, 701]
      signed_mode: shift
      length_strata: [0, 50, 100, 200, 300, 400, 499, 500]
      signed_shift: 1.0
    descriptors:
      turn_window: 20
      parallel_deg: 20.0
      end_steps: 5
      no_capture_win_share: 0.5
      direct_straightness: 0.95
      direct_max_turn_deg: 45.0
      l_turn_deg: 60.0
      l_turn_share: 0.6
      l_turn_time: [0.1, 0.9]
      race_parallel_share: 0.5
      sweep_min_turn_deg: 45.0
      sweep_min_straightness: 0.5
    # The control of the separability claim (issue 14): the actor's own inputs (after its fixed
    # transform, train.pursuit.obs_transform), through the same code.
    inputs:
      probe_games: 500
      probe_folds: 5
      outcome_components: 50
    knn_neighbors: 15
    cv_folds: 5
    gallery_per_strategy: 9
    max_volatility_curves: 1000

predict:
  obstacles:
    seed: 0
    threads: 2
    strategy:
      model: auto
      features: auto
      tree:
        max_iter: 200
        learning_rate: 0.1
        max_depth: 6
        max_leaf_nodes: 31
        l2_regularization: 0.0
        early_stopping: true
      mlp:
        hidden: [128, 64]
        epochs: 60
        lr: 1.0e-3
        batch_size: 256
        weight_decay: 1.0e-4
        dropout: 0.1
      merge_groups: 4
      sensitivity_k: [4, 6, 8, 11, 14]
    performance:
      model: auto
      tree:
        max_iter: 200
        learning_rate: 0.05
        max_depth: 4
        max_leaf_nodes: 31
        l2_regularization: 0.0
        early_stopping: true
      mlp:
        hidden: [128, 64]
        epochs: 60
        lr: 1.0e-3
        batch_size: 256
        weight_decay: 1.0e-4
        dropout: 0.1
      calibration: isotonic
      calibration_by: auto                  # one map, one per familiarity verdict, per tier, or logistic in the familiarity score
      calibration_tiers: [2, 3, 4]          # the tier counts tried
      calibration_choice: path_cv           # chosen by path-CV ECE (transfer: each role under the map of the others)
      features: auto                        # topics + p(blocked) (the text), or + the familiarity score, or + deep KNN
      feature_candidates: [topics_p_blocked, topics_p_blocked_familiarity]   # + topics_p_blocked_knn (and encode keep_knn): see the predictors page
      choose_roles: [shift]                 # source, kind and features are chosen on the validation shift ...
      calibration_roles: [calibrate, shift] # ... and the calibration map fitted here
      bootstrap: 1000                       # paired path-bootstrap resamples of each reported difference
      source: auto                          # learn from the classifier's training frames (fit) or unseen ones
      unseen_roles: [calibrate, fault_calibrate]   # never the choose roles
      folds: 5                              # the unseen pool's cross-fitting, by path
    baselines:
      trust_k: 10
      trust_alpha: 0.0
      trust_pca: 50
      confidnet_hidden: [256]
      confidnet_epochs: 30
    explain:
      n_sigma: 2.0
      top_conditions: 3
      mlp_background: 100
      beeswarm_rows: 1000
      forest_trees: 100
      forest_depth: 10
    analyzer:
      min_similar: 1
      min_expected_accuracy: 0.0
      target_passed_accuracy: 0.98
      confidence_level: 0.9
      candidate_thresholds: 200
      # online only (no frame offline has them): the user's ingested outcomes on similar frames
      # override when they put the classifier below min_expected_accuracy at this confidence
      # (plots/checks/unseen_shifts.csv, adapt_*: ingesting a shifted world without it passed more of
      # its frames at lower accuracy)
      ingested_min_similar: 5
      ingested_confidence: 0.95
    triage:
      train_world: 500
      test_world: 400
      fault: 100
  # The pursuit agent's competency (issue 13): its history, P(capture) before and during the game,
  # and the pursue / wait / decline supervisor with the abort rule.
  pursuit:
    seed: 0
    history_games: 10000
    zero_wait_share: 0.5
    calibrate_fraction: 0.3
    check_times: [10, 30, 60, 120]
    reevaluate_every: 30
    max_wait: 120
    commitment_window: 20
    tokens:
      n_bins: 8
      top_units: 3
      stride: 5
      fit_games: 300
    topics:
      library: tomotopy
      documents: frame
      gamma: 1.0
      alpha: 3.0
      eta: 0.01
      initial_k: 10
      iterations: 200
      infer_iterations: 50
      min_topic_share: 0.01
      max_docs: 3000
    tree:
      max_iter: 200
      learning_rate: 0.05
      max_depth: 4
      max_leaf_nodes: 31
      l2_regularization: 0.0
      early_stopping: true
    calibration: isotonic
    thresholds: 201
    max_captures_lost: 0.05
    reliability_bins: 10
    batch_size: 500
