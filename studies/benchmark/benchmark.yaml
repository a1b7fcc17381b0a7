# fw's benchmark on the simulated tabletop: per difficulty level (sim-tabletop's `difficulty`), the draws (the set's
# `seed`) on which designs are chosen — development — and those on which they are reported — test. `fw run`,
# `fw tune` and `fw ablate` refuse a study whose data touches a test draw unless given --final; `fw benchmark STUDY --level L`
# runs a study over L's test draws and writes its leaderboard row (docs/results/leaderboard.md).
# Development draw 0 is the seed-0 set every study of chapters 5 and 6 was designed on; the test seeds are used by no
# study in studies/ and must stay so.
source: sim-tabletop
level_param: difficulty
default_level: standard
levels:
  easy:     {development: [0, 1, 2], test: [9101, 9102, 9103]}
  standard: {development: [0, 1, 2], test: [9101, 9102, 9103]}
  hard:     {development: [0, 1, 2], test: [9101, 9102, 9103]}
