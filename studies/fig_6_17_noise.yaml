# Fig. 6.17: CLUE-AI tested on frames whose pixels are zeroed with probability p (the models are
# trained on clean frames); the curve is noise_curve.png of the run.
# With torchvision's VGG16 file (the thesis' CNN): --set 'streams.vision.encoders[0]={vgg16: {weights: imagenet, fps: 2}}'
# Measured on the 249 set at sim v7, seed 0 only (README): weighted F1 83.87 % at p = 0, 36.09 at 0.1, 28.76 at 0.3,
# 31.51 at 0.5, 11.78 at 0.8 (thesis: a faster fall after 0.3, slightly above 30 % at 0.8).
extends: clue_ai.yaml
name: fig-6-17-noise
robustness: {pixel_dropout: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]}
