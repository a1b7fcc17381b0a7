# Tree ensembles on the pooled force/torque statistics of LP1: a random forest (this file's head) and
# gradient-boosted trees (--set head=gradient-boosting and the search below searches both, by the `when:` of
# each parameter). `fw tune` searches these; each trial runs 3 seeds of other splits than fw run's (seeds 100-102),
# so the tuned setting is not chosen on the splits it is then reported on.
extends: uci_base.yaml
name: uci-lp1-trees
streams:
  wrench: {modality: wrench, encoders: [standardize, {pool: {stats: [mean, std, min, max, first, last, slope]}}]}
head: {random-forest: {n_estimators: 500}}
search:
  metric: f1_weighted
  direction: maximize
  trials: 20
  protocol: {seeds: 3, first_seed: 100}
  params:
    head: {type: categorical, choices: [random-forest, gradient-boosting]}
    head.random-forest.max_features: {type: categorical, choices: [sqrt, 0.5, all], when: {head: random-forest}}
    head.random-forest.min_samples_leaf: {type: int, low: 1, high: 5, when: {head: random-forest}}
    head.random-forest.class_weight: {type: categorical, choices: [null, balanced], when: {head: random-forest}}
    head.gradient-boosting.learning_rate: {type: float, low: 0.02, high: 0.3, log: true, when: {head: gradient-boosting}}
    head.gradient-boosting.max_iter: {type: int, low: 50, high: 400, step: 50, when: {head: gradient-boosting}}
    head.gradient-boosting.max_leaf_nodes: {type: int, low: 4, high: 31, when: {head: gradient-boosting}}
    head.gradient-boosting.l2_regularization: {type: float, low: 0.0, high: 1.0, when: {head: gradient-boosting}}
