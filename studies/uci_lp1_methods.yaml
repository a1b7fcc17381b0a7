# The UCI force/torque benchmark, LP1 (failures in approach to grasp position): fw's sequence
# heads, a classical baseline and a peer time-series classifier, every row on the same
# group-aware 80/20 splits (10 seeds). The peer is MiniRocket (aeon), what a practitioner would pick.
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
  MiniRocket + ridge (aeon peer): {streams.wrench.encoders: [], head: minirocket}
