# Table 6.6 (and the times of Table 6.7): the recurrent block of CLUE-AI as an Elman RNN or an LSTM
# (attention in both), and the HMM baseline: incremental PCA of the frames with the sound classes
# fused in (early-window), per-class binary HMMs, majority vote; and the symbol-based framework of ch. 5.
# With torchvision's VGG16 file (the thesis' CNN): --set 'streams.vision.encoders[0]={vgg16: {weights: imagenet, fps: 2}}'
# (the HMM row has no CNN: it is not touched by that).
# Measured on the 249 set at sim v7, seed 0 only (README; thesis in brackets): HMM 30.82 (70.75), symbol-based
# framework 87.49 (92.05), CLUE-AI w/ RNN 81.69 (92.34), w/ LSTM 83.87 (94.34).
extends: clue_ai.yaml
name: table-6-6-methods
variants:
  HMM (IPCA of the frames + sound classes):
    streams.vision.encoders: [{frame-pixels: {size: 24}}]
    streams.audio.encoders: [sound-classes]
    streams.gripper: null
    fusion: {early-window: {ws: 2.0, base: vision, events: [audio]}}
    head: {ipca-hmm: {components: 20, passthrough: 3}}
    decision: majority-vote
  # the framework of chapter 5 (saif.yaml) on the same episodes and splits: the scene interpreter's symbols,
  # sound classes and gripper symbols fused early, an LSTM per step, majority vote
  Symbol-based framework:
    streams.vision: {modality: symbols, encoders: [symbolic]}
    streams.audio.encoders: [sound-classes]
    streams.gripper.encoders: [gripper-symbols]
    fusion: {early-window: {ws: 2.0, base: vision}}
    head: {lstm: {hidden: 128, layers: 2}}
    decision: majority-vote
    train: {epochs: 300, lr: 1.0e-3, early_stopping: {patience: 25}}
  CLUE-AI w/ RNN: {"streams.vision.encoders[1]": {rnn: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}}
  CLUE-AI w/ LSTM: {}
