# expect: head: unknown head 'lstn'; did you mean 'lstm'?
# expect: Choices: crf, gru, hmm, ipca-hmm, logreg, lstm, minirocket, mlp, rnn, transformer
extends: base.yaml
head: {lstn: {hidden: 8}}
