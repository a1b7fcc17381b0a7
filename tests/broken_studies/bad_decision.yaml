# expect: decision: Input should be 'majority-vote' or 'episode' (got 'vote')
extends: base.yaml
decision: vote
