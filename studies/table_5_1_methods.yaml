# Table 5.1 (and Fig. 5.9): every step of the fused sequences labelled by LSTM, GRU, HMM and the
# two CRFs; precision, recall and F-score per class and overall, and the mean sequence length.
extends: saif.yaml
name: table-5-1-methods
variants:
  LSTM: {}
  GRU: {head: {gru: {hidden: 128, layers: 2}}}
  HMM: {head: hmm}
  CRF (AROW): {head: {crf: {algorithm: arow}}}
  CRF (L-BFGS): {head: {crf: {algorithm: lbfgs}}}
