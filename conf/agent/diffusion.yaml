# The paper's actor: a diffusion model whose reverse chain yields one logit per action.
name: diffusion
channels: [32, 64, 64]      # encoder conv widths (3x3)
embedding: 256              # flat state embedding
hidden: 128                 # denoiser / head width
critic_hidden: 128
shared_critic_encoder: false  # one encoder for both Q heads (about half the critic's cost)
planes: [mask]              # grid mode: per-orientation placement planes for the encoders (mask, height,
                            # contact, waste); candidates carry their own features: set []
prior_scale: 0.0            # candidates mode: + prior_scale * contact area over the box surface (best fit's score) on the logits
mask_predictor: true        # the paper's feasibility-mask MLP (BCE against the true mask)
mask_mode: "true"           # true | predicted (the mask predictor's own mask, for deployment without the env's)
options: {}                 # an agent of one's own (name: module:Class, a LogitsModule): its keyword
                            # arguments (+agent.options.width=64); refused for the built-in agents
diffusion:
  steps: 100                # T of the noise schedule (the paper: 100)
  schedule: linear          # linear | cosine
  sampler: ddpm             # chain used to act: ddpm (all T steps) | ddim (sample_steps)
  sample_steps: 10
  eta: 0.0
  acting_noise: 1.0         # std of the chain's draws when sampling (0: the noise-free chain acts)
  train_sampler: ddim       # chain run with gradients in the actor loss
  train_steps: 5
  guidance_scale: 0.0       # critic guidance (the paper's eq. 6)
  best_of: 1
  logit_scale: 10.0
  clip: 1.0
  centre: false             # centre the denoised estimate over feasible actions before the clip
  prediction: x0            # denoiser output: x0 (the denoised logits) | epsilon
