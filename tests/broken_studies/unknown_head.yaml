# expect: head: unknown head 'lstn'; did you mean 'lstm'?
# expect: Choices: crf, extra-trees, gradient-boosting, gru, hmm, hydra, ipca-hmm, logreg, lstm, minirocket, mlp, multirocket, random-forest, rnn, transformer
extends: base.yaml
head: {lstn: {hidden: 8}}
