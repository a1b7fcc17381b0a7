# What limits CLUE-AI, one change per row, each row adding to the one before (all three streams, the same
# splits, on clue_ai.yaml's 249-episode set with Table 6.1's shares). What each row tests:
# - the thesis' training settings (Table 6.2: Adam at 1e-4, 40 epochs) may leave the LSTM under-trained on
#   ~170 training episodes: 1e-3 and up to 60 epochs;
# - the MFCC enter the audio CNN raw (coefficient 0 is in the hundreds, the others in tens): z-scored per
#   coefficient on the train split;
# - LOC and DIS differ in what the scene holds after the hand has gone compared with before the task (the object
#   is elsewhere, or gone), not in one frame: every step's features beside their change since the scene was set
#   (0.5 s in: the simulated camera's first frames show the table before the objects are placed), z-scored;
#   audio and gripper cannot tell them apart (both are a silent failed grasp);
# - where things are: 2 x 2 cells of the last feature map instead of its global average;
# - the hand that moves or takes the object is in view for about a second: 5 frames/s instead of 2;
# - the rows after it are each on top of the 5 frames/s row: the thesis' lr 1e-4 (lr 1e-3 did worse than 1e-4 on the
#   thesis' features, and with it the folds' best epochs are the 2nd or 3rd: the LSTM learns the train split by heart),
#   and the LSTM's 10 240 inputs per step (2 x 2 cells of 1280 and their change) cut to their 256 principal
#   components on the train split (an LSTM epoch costs 15-16.5 s on an idle machine here with 10 240 inputs,
#   ~8 s with 256);
# - the change since the scene was set is taken after the CNN, between pooled features of whole cells, where a
#   5-9 px object is a small part of a cell's average: the CNN sees the change instead, each frame's absolute
#   difference from the frame 0.5 s in (`difference_after_s`; the unchanged scene is black, a slid object leaves two
#   patches, a removed one one), at 2 x 2 cells and 5 frames/s (5 120 inputs a step instead of 10 240), and the same
#   as a fourth stream beside the 5 frames/s row's (its own LSTM of 128);
# - with lr 1e-3 the inner folds' validation loss is least at the 2nd-6th epoch while their validation accuracy
#   still rises for many epochs after it (the model grows over-confident on the episodes it gets wrong): the epochs
#   chosen by the inner folds' validation accuracy instead of their loss (`train.early_stopping.monitor: val_acc`);
# - the final fit's epoch count moves a split's score by points: the inner folds' models, each at its best epoch,
#   averaged instead of one refit (`train.early_stopping.final: ensemble`);
# - the fused head may lean on the vision vector alone (1024 of 1152 inputs) and leave the audio and gripper
#   branches untrained: ModDrop (Neverova et al., TPAMI 2016) zeroes a whole stream of an episode while training;
#   and a safe pick-and-place is often called LOC though the gripper tells them apart (it closes on the object, at
#   60-80 N, or on nothing): a linear classifier per stream beside the fused head, its loss added while training
#   (`train.stream_loss: 1.0`, deep supervision; Wang et al., CVPR 2020), so that each stream learns what it can tell
#   on its own before the head learns the train split by heart from the vision vector.
# - the thesis weights the loss so that rarer classes count more (ch. 6.2, `class_weights: balanced`): a safe episode
#   (68 of 249) costs a third of a LOC one (22), while the weighted F weighs each class by its share, safe's the most,
#   and most of the errors are safe episodes called an anomaly: the cross-entropy without class weights;
# - every row above learns ~200 train episodes by heart in 2-4 epochs, from the widest stream (1024 of the head's 1152
#   inputs): decision-level late fusion instead, nothing trained by gradient — each stream summed up over the episode
#   (the camera: the mean, largest, smallest and last change since the scene was set of the 2 x 2 cells' features at
#   5 frames/s; the microphone: each MFCC's mean, std, largest and smallest; the gripper: opening's and force's mean,
#   std, smallest, largest, first, last and slope), a logistic regression per stream, their out-of-fold class
#   log-probabilities weighed by a logistic regression (`fusion: late-stack`, `head: logreg`); and the same with the
#   change at the end (a safe tower stands at the end, an EUA's blocks lie side by side; a DIS object is gone, a LOC
#   one elsewhere) as a classifier of its own beside the change along the episode: four classifiers over the three
#   sensors; and its streams alone. Both were chosen on seeds 10-14 (not the seeds 0-9 these rows report), scored
#   there by a numpy script over the same features: 91.24 +- 3.37 and 93.24 +- 2.05.
# - a moved object of 5-9 px fills little of a 2 x 2 cell: 4 x 4 cells, each cell's 1280 features and their change
#   read by one layer to 32 shared by the 16 cells (`cells: 16, project: 32`: finer places for few weights);
# - a slid object lowers its features in one cell and raises them in another, a removed one only lowers them: per
#   channel the largest and the smallest change over the 4 x 4 cells since the scene was set, beside the cells' mean
#   (`delta: {cells: 16}`, 3 840 inputs a step), instead of the 2 x 2 cells; and the same change as a fourth stream
#   beside the 5 frames/s row's vision stream (its own LSTM of 128);
# - the hand slides a LOC object up to 32 cm sideways, to the side of the head camera's view or out of it: a
#   camera that frames the table the tasks use (`camera: workspace`, centred and higher) at 160 px, where an object
#   at the table's centre is as large as at 128 px of the head camera (the same scenes, labels and splits; the runs
#   are other draws from the first detection on), on the 5 frames/s row and at lr 1e-4, and rendered at 224 px; and
#   both cameras at once: the workspace camera's frames as a fourth stream beside the head camera's (the same runs).
# Measured on the 249 set at sim v7, seeds 0-2 (README): thesis settings 75.59 +- 6.27 %, lr 1e-3 67.92 +- 2.94,
# + z-scored MFCC 70.78 +- 3.82, + change 78.67 +- 9.80, + 2 x 2 cells 80.86 +- 10.23, + 5 frames/s 85.17 +- 2.95;
# + 5 frames/s over 10 seeds (0-9): 82.32 +- 4.86 (seeds 3-9: 72.93, 87.06, 87.44, 84.27, 79.99, 76.95, 79.09 = 81.10 +- 5.00);
# at lr 1e-4 on top of 5 frames/s, seeds 0-2: 87.78, 87.46, 78.82 = 84.69 +- 4.15 (LOC F1 75, 0, 40; 22-23 min of
# training a split); on seed 0 only (the 5 frames/s row there: 87.64): 256 principal components 80.04 (safe F1 63,
# LOC 53), the same at lr 1e-4 85.90 (1342 s), a learned projection to 256 83.75 (321 s), the same at lr 1e-4
# 78.88 (292 s), ModDrop 74.35; 4 x 4 cells, each cell's features and their change through one layer to 32 shared by
# the cells (82 k weights instead of 21 M), 55.86 at lr 1e-3 (782 s) and 61.86 at lr 1e-4 (957 s): finer cells for
# fewer weights lose on every class; the largest and smallest change over 4 x 4 cells instead of the 2 x 2 cells,
# seed 0: 78.12 at lr 1e-3 (789 s; LOC recall 100 %, but safe F1 64, SPC 77) and 76.40 at lr 1e-4 (1311 s); as a
# fourth stream beside the 5 frames/s row's at lr 1e-4, seed 1 (the split whose four LOC episodes that row misses):
# 84.73 (2121 s), LOC still 0 of 4 (three taken for DIS, one for EUA), against 87.46 without it; the 5 frames/s row at
# lr 1e-4 seen by the workspace camera at 160 px, seeds 1 and 2: 78.03 and 82.95 (the head camera's: 87.46, 78.82),
# LOC 2 and 3 of 4 found (the head camera's: 0 and 1), DIS, safe and EUA episodes lost instead; the same camera
# rendered at 224 px (the EfficientNet's input size; smaller frames are scaled up to it), seeds 0-2: 84.04, 84.10,
# 79.57 = 82.57 +- 2.12 (the head camera's 84.69 +- 4.15), LOC 3 of 5, 2 and 1 of 4; both cameras at once (the head
# camera and, as a fourth stream, the workspace camera at 160 px: `extra_cameras`, the head set plus those frames),
# seed 1: 80.86 (head alone 87.46, workspace alone 78.03), LOC 0 of 4, two DIS called LOC.
# The epochs chosen by the inner folds' validation accuracy (a tie to the less validation loss), seeds 0-2: 87.97,
# 83.41, 70.87 = 80.75 +- 7.23 (the 5 frames/s row by the loss: 85.17 +- 2.95); folds' best epochs 8,3,4; 7,5,9;
# 16,7,6; 1254, 2657, 1492 s of training (seeds 1, 2 with tests beside them).
# The inner folds' three models, each at its best epoch, averaged instead of a refit (`final: ensemble`), seeds 0-2:
# 87.17, 77.04, 83.99 = 82.73 +- 4.23 (the 5 frames/s row's refit: 85.17 +- 2.95); folds' best epochs 3,3,3; 2,4,2;
# 2,7,2; LOC 3 of 13; 1741 (tests beside it), 1065, 1037 s of training.
# The CNN seeing each frame's difference from the frame 0.5 s in instead of the frame, seed 0: 65.59 (LOC 2 of 5,
# 9 of 13 safe episodes lost: a task done right changes the scene as a LOC does); as a fourth stream
# beside the 5 frames/s row's, seeds 0-2: 87.61, 84.55, 72.06 = 81.41 +- 6.73 (LOC 3 of 5, 0 of 4, 2 of 4).
# A linear classifier per stream beside the fused head (`train.stream_loss: 1.0`), seed 0: 85.15 (folds' best epochs
# 2, 2, 2; the three safe stacks still called EUA, LOC 2 of 5; 952 s of training).
# The cross-entropy without class weights, seed 0: 84.20 (10 of 13 safe kept, LOC 3 of 5; folds' best epochs 6, 3,
# 4; 746 s of training). The head camera rendered at 224 px, seeds 0, 1: 81.98, 80.65 (LOC 4 of 5 on seed 0, seed 1's
# four still called DIS; 6 of 13 safe lost on seed 0).
# Stacked classifiers per stream (`late-stack`), seeds 0-9: the three streams' summaries 87.12 +- 5.66 (safe stacks
# still EUA: 20 of 24); the change at the end as a classifier of its own (four over the three sensors) 90.30 +- 3.39
# (LOC F1 57, DIS 79, safe 95, EUA 93; 30-45 s a split).
# fw run studies/clue_ai_steps.yaml simulates the set on first use.
extends: clue_ai.yaml
name: clue-ai-steps
variants:
  CLUE-AI, thesis settings (lr 1e-4, 40 epochs): {}
  lr 1e-3, up to 60 epochs: &lr {train.lr: 1.0e-3, train.epochs: 60, train.early_stopping.patience: 15}
  + z-scored MFCC: &mfcc
    <<: *lr
    streams.audio.encoders: [{mfcc: {hop_ms: 32}}, standardize,
                             {mfcc-cnn: {channels: [8, 16, 16, 32], kernel: [3, 3], stride: [2, 1]}}]
  + change since the scene was set: &delta
    <<: *mfcc
    streams.vision.encoders: [{efficientnet-lite0: {fps: 2}}, {delta: {after_s: 0.5}}, standardize,
                              {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}]
  + 2 x 2 cells: &cells
    <<: *mfcc
    streams.vision.encoders: [{efficientnet-lite0: {fps: 2, grid: 2}}, {delta: {after_s: 0.5}}, standardize,
                              {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}]
  + 5 frames/s: &fps5
    <<: *mfcc
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5}}, standardize,
                              {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}]
  the same at the thesis' lr 1e-4, 40 epochs:
    <<: *fps5
    train.lr: 1.0e-4
    train.epochs: 40
    train.early_stopping.patience: 10
  the frames' change since the scene was set instead of the frames:
    <<: *mfcc
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 2, difference_after_s: 0.5}}, standardize,
                              {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}]
  the frames' change since the scene was set as a fourth stream beside the frames:
    <<: *fps5
    streams.changes:
      modality: frames
      encoders: [{efficientnet-lite0: {fps: 5, grid: 2, difference_after_s: 0.5}}, standardize,
                 {lstm: {hidden: 128, layers: 1, attention: true, input_dropout: 0.4}}]
  a classifier per stream beside the fused head (deep supervision):
    <<: *fps5
    train.stream_loss: 1.0
  the cross-entropy without class weights:
    <<: *fps5
    train.class_weights: none
  the epochs chosen by validation accuracy:
    <<: *fps5
    train.early_stopping.monitor: val_acc
  the inner folds' models as an ensemble instead of a refit:
    <<: *fps5
    train.early_stopping.final: ensemble
  each stream summed up over the episode, a classifier per stream, their probabilities stacked: &stack
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5, keep: false}},
                              {pool: {stats: [mean, max, min, last]}}]
    streams.audio.encoders: [{mfcc: {hop_ms: 32}}, {pool: {stats: [mean, std, max, min]}}]
    streams.gripper.encoders: [{channels: {names: [opening, force]}},
                               {pool: {stats: [mean, std, min, max, first, last, slope]}}]
    fusion: late-stack
    head: logreg
  + the change at the end apart from the change along the episode (four classifiers stacked): &stack4
    <<: *stack
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5, keep: false}},
                              {pool: {stats: [mean, max, min]}}]
    streams.end:
      modality: frames
      encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5, keep: false}}, {pool: {stats: [last]}}]
  the four stacked classifiers' camera alone (its two): {<<: *stack4, streams.audio: null, streams.gripper: null}
  the four stacked classifiers' microphone alone: {<<: *stack4, streams.vision: null, streams.end: null, streams.gripper: null}
  the four stacked classifiers' gripper alone: {<<: *stack4, streams.vision: null, streams.end: null, streams.audio: null}
  + 256 principal components of each step: &pca
    <<: *mfcc
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5}}, standardize,
                              {pca: {components: 256}},
                              {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}]
  + 256 principal components at lr 1e-4, 40 epochs:
    <<: *pca
    train.lr: 1.0e-4
    train.epochs: 40
    train.early_stopping.patience: 10
  + a learned projection to 256 before the LSTM: &proj
    <<: *mfcc
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5}}, standardize,
                              {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4, project: 256}}]
  + a learned projection at lr 1e-4, 40 epochs:
    <<: *proj
    train.lr: 1.0e-4
    train.epochs: 40
    train.early_stopping.patience: 10
  + stream dropout 0.3 (ModDrop):
    <<: *fps5
    fusion: {late-concat: {stream_dropout: 0.3}}
  + 4 x 4 cells through a projection shared by the cells: &cells4
    <<: *mfcc
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 4}}, {delta: {after_s: 0.5}}, standardize,
                              {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4, project: 32,
                                      cells: 16}}]
  + 4 x 4 cells through a shared projection at lr 1e-4, 40 epochs:
    <<: *cells4
    train.lr: 1.0e-4
    train.epochs: 40
    train.early_stopping.patience: 10
  + what appeared and what vanished anywhere (4 x 4 cells, each channel's largest rise and fall): &extremes
    <<: *mfcc
    streams.vision.encoders: [{efficientnet-lite0: {fps: 5, grid: 4}}, {delta: {after_s: 0.5, cells: 16}}, standardize,
                              {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}]
  + what appeared and what vanished anywhere at lr 1e-4, 40 epochs:
    <<: *extremes
    train.lr: 1.0e-4
    train.epochs: 40
    train.early_stopping.patience: 10
  + what appeared and what vanished anywhere, a fourth stream beside the 5 frames/s row's, lr 1e-4, 40 epochs:
    <<: *fps5
    train.lr: 1.0e-4
    train.epochs: 40
    train.early_stopping.patience: 10
    streams.changes:
      modality: frames
      encoders: [{efficientnet-lite0: {fps: 5, grid: 4}}, {delta: {after_s: 0.5, cells: 16, keep: false}}, standardize,
                 {lstm: {hidden: 128, layers: 1, attention: true, input_dropout: 0.4}}]
  + the head camera rendered at 224 px (the EfficientNet's input size):
    <<: *fps5
    data.params.image_size: 224
  + a camera that frames the whole table (160 px): &workspace
    <<: *fps5
    data.params.camera: workspace
    data.params.image_size: 160
  + a camera that frames the whole table at lr 1e-4, 40 epochs: &workspace_lr4
    <<: *workspace
    train.lr: 1.0e-4
    train.epochs: 40
    train.early_stopping.patience: 10
  + a camera that frames the whole table at 224 px, lr 1e-4, 40 epochs:
    <<: *workspace_lr4
    data.params.image_size: 224
  + a second camera that frames the whole table (160 px) beside the head camera, lr 1e-4, 40 epochs:
    <<: *fps5
    train.lr: 1.0e-4
    train.epochs: 40
    train.early_stopping.patience: 10
    data.params.extra_cameras: {workspace: 160}
    streams.workspace:
      modality: frames.workspace
      encoders: [{efficientnet-lite0: {fps: 5, grid: 2}}, {delta: {after_s: 0.5}}, standardize,
                 {lstm: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}]
