# Tiny params for cluster_pursuit (merged into the end-to-end test's params): the tiny run has 60 test
# games of ≤ 100 steps, so UMAP's neighbourhood, the k sweep and the folds shrink to fit.
cluster:
  pursuit:
    behaviours:
      length: 10
    embedding:
      pca_components: 10
      n_neighbors: 10
      n_epochs: 100
    k:
      k_min: 2
      k_max: 6
      n_init: 1
    knn_neighbors: 5
    cv_folds: 3
    gallery_per_strategy: 2
    max_volatility_curves: 60
