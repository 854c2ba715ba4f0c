# Tiny params for encode_obstacles (merged into the end-to-end test's params): a few dozen 64 px
# frames, so the vocabularies, the HDP and the baselines' neighbourhoods shrink to fit.
encode:
  obstacles:
    threads: 1
    words:
      n_words: 8
      colour_words: 4
      colour_blocks: 4
      fit_frames: 50
      max_fit_descriptors: 5000
    topics:
      initial_k: 2
      iterations: 20
      infer_iterations: 10
      max_docs: 50
    familiarity:
      knn_k: 2
      keep_knn: true       # the online parity test compares the service's deep-KNN search with the stage's
      max_fit_rows: 50
      parce_fit_frames: 30
      parce_epochs: 1
    novelty:
      image_stats_components: 5
      max_fit_rows: 50
      bootstrap: 20
    interpreter:
      min_support: 1
    consistency:
      pairs_per_cell: 10
