# expect: head: a component is a name or a one-key mapping
extends: base.yaml
head: {lstm: {hidden: 8}, gru: {}}
