# expect: head: unknown head 'lstn'; did you mean 'lstm'?
# expect: Choices: gru, lstm, mlp, rnn
extends: base.yaml
head: {lstn: {hidden: 8}}
