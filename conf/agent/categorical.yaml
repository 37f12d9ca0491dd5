# The ablation: a plain categorical actor on the same encoder, critic and loss.
name: categorical           # or an agent of one's own: module:Class (a LogitsModule subclass)
channels: [32, 64, 64]
embedding: 256
hidden: 128
critic_hidden: 128
shared_critic_encoder: false  # one encoder for both Q heads (about half the critic's cost)
planes: [mask]              # grid mode: per-orientation placement planes for the encoders (mask, height,
                            # contact, waste); candidates carry their own features: set []
prior_scale: 0.0            # candidates mode: + prior_scale * contact area over the box surface (best fit's score) on the logits
mask_predictor: true
mask_mode: "true"
options: {}                 # an agent of one's own (name: module:Class, a LogitsModule): its keyword
                            # arguments (+agent.options.width=64); refused for the built-in agents
