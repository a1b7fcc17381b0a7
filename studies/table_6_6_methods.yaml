# Table 6.6 (and the times of Table 6.7): the recurrent block of CLUE-AI as an Elman RNN or an LSTM
# (with attention both), and the IPCA + HMM baseline on the frames (fused with the audio stage).
# Without torchvision's VGG16 file: --set 'streams.vision.encoders[0]=efficientnet-lite0'
extends: clue_ai.yaml
name: table-6-6-methods
variants:
  HMM (IPCA of the frames):
    streams.vision.encoders: [{frame-pixels: {size: 32}}]
    streams.gripper: null
    streams.audio.encoders: [{sound-classes: {}}]
    fusion: ipca-hmm-fusion
    head: ipca-hmm
  CLUE-AI w/ VGG16-RNN: {"streams.vision.encoders[1]": {rnn: {hidden: 512, layers: 1, attention: true, input_dropout: 0.4}}}
  CLUE-AI w/ VGG16-LSTM: {}
