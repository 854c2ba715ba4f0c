# Tiny params for cluster_obstacles and predict_obstacles (merged into the end-to-end test's params):
# a few dozen frames, so the embedding, the k sweep, the models and the draws shrink to fit.
cluster:
  obstacles:
    fit_rows: 200
    embedding:
      pca_components: 5
      n_neighbors: 5
      n_epochs: 50
    k:
      k_min: 2
      k_max: 4
      n_init: 1
    knn_neighbors: 3
    cv_folds: 2
    gallery_per_strategy: 2

predict:
  obstacles:
    threads: 1
    strategy:
      tree:
        max_iter: 10
        early_stopping: false
      mlp:
        hidden: [8]
        epochs: 3
      merge_groups: 2
      sensitivity_k: [2, 3]
    performance:
      tree:
        max_iter: 10
        early_stopping: false
      mlp:
        hidden: [8]
        epochs: 3
      folds: 2
      bootstrap: 20
    baselines:
      trust_k: 2
      trust_pca: 4
      confidnet_hidden: [8]
      confidnet_epochs: 2
    explain:
      mlp_background: 10
      beeswarm_rows: 10
      forest_trees: 5
      forest_depth: 3
    triage:
      train_world: 5
      test_world: 5
      fault: 5
