# Tiny params for predict_pursuit, deep-merged over params.yaml with the other tiny_params_*.yaml.
predict:
  pursuit:
    history_games: 12
    zero_wait_share: 0.5
    calibrate_fraction: 0.5
    check_times: [5, 10]
    reevaluate_every: 10
    max_wait: 20
    tokens:
      fit_games: 4
    topics:
      iterations: 20
      infer_iterations: 10
      max_docs: 50
    tree:
      max_iter: 10
    thresholds: 11
    batch_size: 7
