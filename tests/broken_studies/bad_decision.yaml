# expect: decision: Input should be 'majority-vote' or 'episode' (got 'vote'); allowed: 'majority-vote' or 'episode'
extends: base.yaml
decision: vote
