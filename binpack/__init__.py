"""binpack: online 3D bin packing with diffusion-model reinforcement learning, on TorchRL."""
