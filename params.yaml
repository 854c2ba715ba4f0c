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
      track_velocity_sigma: 8.0
      reward: seed
      capture_bonus: 1500.0
      loss_penalty: 1500.0

record:
  pursuit:
    batch_size: 5000
    save_steps: true
    baselines:
      policies: [bearing, bearing_full_speed, intercept, pn]
      pn_gain: 3.0
    speed_bins: [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    distance_bins: [0.0, 200.0, 400.0, 600.0, 800.0, 1000.0, 1200.0]
    angle_bins: 12
