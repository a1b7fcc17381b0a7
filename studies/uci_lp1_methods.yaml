# The UCI force/torque benchmark, LP1 (failures in approach to grasp position): fw's sequence
# heads and a classical baseline beside the peers a practitioner would try (a random forest and gradient-boosted
# trees on summary statistics; aeon's MiniRocket, MultiRocket and HYDRA on the series), every row on the same
# group-aware 80/20 splits (10 seeds), so the paired test pairs any two rows. The other problems run with the same
# file: --set name=uci-lp2-methods --set data.params.root=FOLDER --set 'data.params.problems=[lp2]' (lp2, lp3,
# lp5; the name keeps each problem's runs apart in MLflow); the peers' own protocol
# (stratified after removing repeated recordings): --set protocol.dedupe=true --set protocol.groups=off.
extends: uci_base.yaml
name: uci-lp1-methods
variants:
  LSTM (2 x 128): {head: {lstm: {hidden: 128, layers: 2}}}
  GRU (2 x 128): {head: {gru: {hidden: 128, layers: 2}}}
  HMM (per-class, Viterbi + vote): {head: hmm, decision: majority-vote}
  CRF (L-BFGS + vote): {head: {crf: {algorithm: lbfgs}}, decision: majority-vote}
  CRF (AROW + vote): {head: {crf: {algorithm: arow}}, decision: majority-vote}
  logistic regression on pooled stats (classical):
    streams.wrench.encoders: [standardize, {pool: {stats: [mean, std, min, max, first, last, slope]}}]
    head: logreg
  # fw's own tree row: extremely randomised trees on 15 statistics per axis (the peers' 7, the quartiles, the
  # largest magnitude, the summed change and its spread, when the extremes came), half the statistics tried at each
  # split and the classes weighed inversely to their shares; picked on other splits (seeds 100-109) of LP1-LP5,
  # not by its figures on the ones reported (a second version, searched for after the first, the forest's
  # defaults, fell short on those). On seeds 100-109 of the splits before commit da62589 it led the peers' best on
  # LP3-LP5 and trailed it on LP1 (-0.56) and LP2 (-1.67), less than the first version did on LP2 (-4.08); on the
  # new splits it trails on LP1-LP4 and leads on LP5, and the same screening still picks it (docs/results/uci.md)
  extra trees on 15 pooled stats (fw):
    streams.wrench.encoders:
      - standardize
      - {pool: {stats: [mean, std, min, max, first, last, slope, variation, diff_std, q25, median, q75, argmax,
                        argmin, abs_max]}}
    head: {extra-trees: {max_features: 0.5, class_weight: balanced}}
  # the peers: what a practitioner gets in a few lines of scikit-learn or aeon, here on fw's splits
  random forest on pooled stats (peer, 500 trees):
    streams.wrench.encoders: [standardize, {pool: {stats: [mean, std, min, max, first, last, slope]}}]
    head: random-forest
  gradient boosting on pooled stats (peer):
    streams.wrench.encoders: [standardize, {pool: {stats: [mean, std, min, max, first, last, slope]}}]
    head: gradient-boosting
  MiniRocket + ridge (aeon peer): {streams.wrench.encoders: [], head: minirocket}
  MultiRocket + ridge (aeon peer): {streams.wrench.encoders: [], head: multirocket}
  HYDRA + ridge (aeon peer): {streams.wrench.encoders: [], head: hydra}
