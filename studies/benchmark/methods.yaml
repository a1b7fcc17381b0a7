# The shipped methods of the leaderboard (docs/results/leaderboard.md), one row each, on the benchmark's set: draws
# of 60 episodes in Table 6.1's shares of 7 classes, 64 px frames, the realistic scene interpreter, 10 holdout
# splits in each test draw (this file's five rows of a level: about 50 minutes on a 2-core CPU with --workers 2; the
# leaderboard's sixth row, detect then identify, is studies/online_detect.yaml's, with its own command).
#   fw benchmark studies/benchmark/methods.yaml --level standard --workers 2    (and easy, hard; --development)
# Draws of the 249 episodes of clue_ai.yaml: --set data.params.episodes=249 --set data.params.image_size=128 (rows
# of another set: the leaderboard keeps them apart).
# The late-stack rows are those of clue_ai_steps.yaml (fw's best identifier), CLUE-AI as the thesis trains it is
# clue_ai.yaml, the symbol-based rows are Table 5.1's heads on the same set (its early fusion and majority vote).
extends: clue_ai.yaml
name: benchmark-methods
data: {params: {episodes: 60, image_size: 64}}
explain: {episodes: 0, per_class: false}
variants:
  late-stack, four classifiers (the change at the end apart):
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5, keep: false}},
                              {pool: {stats: [mean, max, min]}}]
    streams.end:
      modality: frames
      encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5, keep: false}}, {pool: {stats: [last]}}]
    streams.audio.encoders: [{mfcc: {hop_ms: 32}}, {pool: {stats: [mean, std, max, min]}}]
    streams.gripper.encoders: [{channels: {names: [opening, force]}},
                               {pool: {stats: [mean, std, min, max, first, last, slope]}}]
    fusion: late-stack
    head: logreg
  late-stack, three streams:
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5, keep: false}},
                              {pool: {stats: [mean, max, min, last]}}]
    streams.audio.encoders: [{mfcc: {hop_ms: 32}}, {pool: {stats: [mean, std, max, min]}}]
    streams.gripper.encoders: [{channels: {names: [opening, force]}},
                               {pool: {stats: [mean, std, min, max, first, last, slope]}}]
    fusion: late-stack
    head: logreg
  CLUE-AI, thesis settings: {}
  symbol-based, CRF (L-BFGS): &symbols
    streams.vision: {modality: symbols, encoders: [symbolic]}
    streams.audio.encoders: [sound-classes]
    streams.gripper.encoders: [gripper-symbols]
    fusion: {early-window: {ws: 2.0, base: vision}}
    head: {crf: {algorithm: lbfgs}}
    decision: majority-vote
  symbol-based, HMM:
    <<: *symbols
    head: hmm
