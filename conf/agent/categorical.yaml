# The ablation: a plain categorical actor on the same encoder, critic and loss.
name: categorical
channels: [32, 64, 64]
embedding: 256
hidden: 128
critic_hidden: 128
planes: [mask]             # per-orientation placement planes for the encoders: mask, height, contact, waste
mask_predictor: true
mask_mode: "true"
