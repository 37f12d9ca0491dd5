"""The diffusion actor: a reverse denoising chain that generates one logit per action.

Following D2SAC-style discrete diffusion policies (Du et al., 2023), the chain runs
from Gaussian noise ``x_T`` to ``x_0`` in R^A, conditioned on the state encoding; ``x_0``
times ``logit_scale`` are the logits (``logits`` key) of the masked categorical policy that
:func:`~binpack.modules.policy.make_actor` puts on top (a large finite negative on infeasible
actions, never ``-inf``). ``RANDOM`` exploration samples the chain's noise (and the actor
samples the action); otherwise the noise-free chain runs from ``x_T = 0`` and the actor takes
the argmax, so evaluation is reproducible and independent of the batch (best-of-n excepted:
its chains always draw noise). Samplers: DDPM over
all ``T`` steps (the paper's) and DDIM over a sub-sequence of ``sample_steps``; linear or
cosine schedules; optional critic guidance (the paper's eq. 6: the reverse mean is shifted by
``guidance_scale * sigma_t^2 * grad_x log p(y=1 | x_t)``, with the log-likelihood of
optimality linear in the logits, log p(y=1 | x) = <x, Q> + const, Q the critic's twin-min
values standardised over the feasible actions, so the gradient is Q itself; DDIM applies the
same gradient to its noise estimate); optional best-of-n (n chains, the logits of the chain
whose best action has the highest twin-min Q).

``acting_noise`` scales the draws when sampling (0: the noise-free chain acts, its action
still sampled from its logits; best-of-n chains excepted). ``record_noise``: every call writes
its chain's noise as ``chain_noise`` (zeros for the noise-free chain). Sampling (``RANDOM``,
as in TorchRL's collectors) always draws afresh; otherwise stored noise is reused when present
(TorchRL's losses run under deterministic exploration), so the logits of a stored transition
are an exact function of (state, noise): the exact log-probability PPO needs. Two collector
behaviours make this rule the one that works: a collector carries ``chain_noise`` from step to
step as an input key (so acting must not reuse it), and it records only the output keys of a
dry run made under deterministic exploration (hence the zeros there).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from binpack.modules import make_actor
    >>> actor = make_actor(DiffusionLogits(container=(10, 10, 10), orientations=1, steps=10,
    ...                                    channels=(8,), embedding=16, hidden=16))
    >>> td = TensorDict({"height_map": torch.zeros(2, 10, 10, dtype=torch.long),
    ...                  "items": torch.full((2, 1, 3), 2),
    ...                  "action_mask": torch.ones(2, 100, dtype=torch.bool)}, batch_size=[2])
    >>> actor(td)["action"].shape
    torch.Size([2])
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn
from torch.nn import functional as F

from binpack.checks import require_int
from binpack.modules.encoder import StateEncoder, candidate_input_size, candidate_inputs
from binpack.modules.policy import LogitsModule, is_random, start_near_zero
from binpack.modules.precision import OutputLinear, output_addmm

SAMPLERS = ("ddpm", "ddim")
PREDICTIONS = ("x0", "epsilon")


class NoiseSchedule(nn.Module):
    """DDPM variance schedule with T steps (``"linear"`` 1e-4 .. 2e-2 scaled to T, or ``"cosine"``)."""

    def __init__(self, steps: int = 100, kind: str = "linear") -> None:
        super().__init__()
        if steps < 1:
            raise ValueError(f"diffusion steps must be >= 1, got {steps}")
        if kind == "linear":
            scale = 1000 / steps
            betas = torch.linspace(scale * 1e-4, min(scale * 2e-2, 0.999), steps, dtype=torch.float64)
        elif kind == "cosine":
            s = 0.008
            t = torch.linspace(0, steps, steps + 1, dtype=torch.float64) / steps
            f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
            betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
        else:
            raise ValueError(f"unknown noise schedule {kind!r}; expected 'linear' or 'cosine'")
        alphas = 1 - betas
        cumprod = torch.cumprod(alphas, 0)
        previous = torch.cat([torch.ones(1, dtype=torch.float64), cumprod[:-1]])
        self.steps = steps
        for name, value in {
            "betas": betas,
            "alphas": alphas,
            "alphas_cumprod": cumprod,
            "alphas_cumprod_prev": previous,
            "posterior_variance": betas * (1 - previous) / (1 - cumprod),
            "posterior_mean_x0": betas * previous.sqrt() / (1 - cumprod),
            "posterior_mean_xt": (1 - previous) * alphas.sqrt() / (1 - cumprod),
        }.items():
            self.register_buffer(name, value.float(), persistent=False)

    def ddim_timesteps(self, count: int) -> list[int]:
        """``count`` evenly spaced step indices in [0, T), descending from T - 1 (the DDIM
        sub-sequence; one step is T - 1 alone: the chain starts from noise whatever its length)."""
        count = max(1, min(count, self.steps))
        if count == 1:
            return [self.steps - 1]
        return sorted({round(i * (self.steps - 1) / max(count - 1, 1)) for i in range(count)}, reverse=True)

    def add_noise(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Forward process q(x_t | x_0) for step indices ``t`` (N,)."""
        a = self.alphas_cumprod[t].view(-1, *([1] * (x0.ndim - 1)))
        return a.sqrt() * x0 + (1 - a).sqrt() * noise


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of (float) step indices, (len(t), dim)."""
    half = dim // 2
    frequencies = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / half)
    angles = t.float().unsqueeze(1) * frequencies
    return torch.cat([angles.sin(), angles.cos()], 1)


class FlatDenoiser(nn.Module):
    """epsilon(x_t, t, c) for the grid: an MLP on [x_t, emb(t), c]. The condition's and the
    step's contributions to the first layer are computed once per chain, so a reverse step
    costs one (A x hidden) product and two small layers."""

    def __init__(self, actions: int, condition: int, hidden: int = 128, time_dim: int = 64) -> None:
        super().__init__()
        self.x_in = nn.Linear(actions, hidden)
        self.c_in = nn.Linear(condition, hidden, bias=False)
        self.t_in = nn.Sequential(nn.Linear(time_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
        self.body = nn.Sequential(nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(), OutputLinear(hidden, actions))
        self.time_dim = time_dim

    def prepare(self, condition: torch.Tensor, timesteps: torch.Tensor, extra: torch.Tensor | None = None):
        """Per-chain constants: the condition term (N, hidden) and step terms (S, hidden)."""
        return self.c_in(condition) + self.x_in.bias, self.t_in(timestep_embedding(timesteps, self.time_dim))

    def forward(self, x: torch.Tensor, prepared, step: int) -> torch.Tensor:
        # functional calls: at batch 1 the chain is bound by per-op overhead, not arithmetic
        condition, times = prepared
        hidden = F.silu(torch.addmm(condition + times[step], x, self.x_in.weight.t()))
        second, last = self.body[1], self.body[3]
        hidden = F.silu(torch.addmm(second.bias, hidden, second.weight.t()))
        return output_addmm(last.bias, hidden, last.weight)

    def predict(self, x: torch.Tensor, condition: torch.Tensor, t: torch.Tensor, extra=None) -> torch.Tensor:
        """epsilon for a batch of (x_t, t) pairs, ``t`` (N,) step indices (the denoising loss)."""
        condition, times = self.prepare(condition, t, extra)
        return self.body(x @ self.x_in.weight.t() + condition + times)


class SetDenoiser(nn.Module):
    """epsilon(x_t, t, c) for candidates: one shared MLP per candidate on [x_t[k], x_t[k] -
    mean(x_t), its features, emb(t), c], so candidates are scored alike whatever their order."""

    def __init__(self, features: int, condition: int, hidden: int = 128, time_dim: int = 64) -> None:
        super().__init__()
        self.x_in = nn.Linear(2, hidden)
        self.e_in = nn.Linear(features, hidden, bias=False)
        self.c_in = nn.Linear(condition, hidden, bias=False)
        self.t_in = nn.Sequential(nn.Linear(time_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
        self.body = nn.Sequential(nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(), OutputLinear(hidden, 1))
        self.time_dim = time_dim

    def prepare(self, condition: torch.Tensor, timesteps: torch.Tensor, extra: torch.Tensor | None = None):
        per_candidate = self.e_in(extra) + self.c_in(condition).unsqueeze(1)
        return per_candidate, self.t_in(timestep_embedding(timesteps, self.time_dim))

    def forward(self, x: torch.Tensor, prepared, step: int) -> torch.Tensor:
        per_candidate, times = prepared
        return self._epsilon(x, per_candidate, times[step].view(1, 1, -1))

    def predict(self, x: torch.Tensor, condition: torch.Tensor, t: torch.Tensor, extra=None) -> torch.Tensor:
        """epsilon for a batch of (x_t, t) pairs, ``t`` (N,) step indices (the denoising loss)."""
        per_candidate, times = self.prepare(condition, t, extra)
        return self._epsilon(x, per_candidate, times.unsqueeze(1))

    def _epsilon(self, x, per_candidate, times):
        inputs = torch.stack([x, x - x.mean(1, keepdim=True)], -1)
        return self.body(self.x_in(inputs) + per_candidate + times).squeeze(-1)


class DiffusionLogits(LogitsModule):
    """Diffusion policy logits over the env's discrete actions (see the module docstring).

    Args:
        container, orientations, action_mode, num_candidates, lookahead: the env's.
        channels, embedding: the encoder; hidden: the denoiser's width.
        steps: T of the noise schedule (the paper: 100); ``schedule``: linear | cosine.
        sampler: chain used to act, ``"ddpm"`` (all T steps) or ``"ddim"`` (``sample_steps``).
        eta: DDIM noise (0 deterministic updates, 1 DDPM-like).
        acting_noise: the standard deviation of the chain's Gaussian draws when sampling: 1 the
            chain as its schedule defines it, 0 the noise-free chain (the action is still
            sampled from its logits), between them a cooler chain.
        train_sampler, train_steps: the chain run with gradients in training
            (``compute(td, train=True)``, what :class:`~binpack.objectives.PackingSACLoss` uses).
        guidance_scale: critic guidance weight (needs :meth:`attach_critic`); best_of: chains
            per decision, the one whose best action has the highest Q wins (needs the critic).
        logit_scale: logits = logit_scale * x_0; clip: |x_0| bound of the denoised estimate
            (a tanh soft clip, so gradients never vanish at the bound).
        centre: subtract the denoiser's mean output over the feasible actions before the clip,
            so no loss can push every action into the clip's floor together (a softmax cannot
            see a common shift, but the clip's saturation can: where every output sits at the
            floor the gradient vanishes and the policy is its prior alone).
        prediction: what the denoiser outputs, ``"x0"`` (the denoised logits; gradients through
            the chain stay well scaled) or ``"epsilon"`` (the noise, as in DDPM image models).
        record_noise: write/reuse ``chain_noise`` (exact log-probabilities for PPO).
        options: those of :class:`~binpack.modules.policy.LogitsModule` (planes, mask
            predictor, prior).
    """

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        num_candidates: int = 64,
        lookahead: int = 1,
        channels: Sequence[int] = (32, 64, 64),
        embedding: int = 256,
        hidden: int = 128,
        steps: int = 100,
        schedule: str = "linear",
        sampler: str = "ddpm",
        sample_steps: int = 10,
        eta: float = 0.0,
        train_sampler: str = "ddim",
        train_steps: int = 5,
        guidance_scale: float = 0.0,
        best_of: int = 1,
        logit_scale: float = 10.0,
        clip: float = 1.0,
        prediction: str = "x0",
        centre: bool = False,
        acting_noise: float = 1.0,
        record_noise: bool = False,
        **options,
    ) -> None:
        super().__init__(container, orientations, action_mode, num_candidates, lookahead, **options)
        for name, value in (("sampler", sampler), ("train_sampler", train_sampler)):
            if value not in SAMPLERS:
                raise ValueError(f"unknown {name} {value!r}; expected one of {SAMPLERS}")
        if prediction not in PREDICTIONS:
            raise ValueError(f"unknown prediction {prediction!r}; expected one of {PREDICTIONS}")
        if best_of < 1:
            raise ValueError(f"best_of must be >= 1, got {best_of}")
        for name, value in (("sample_steps", sample_steps), ("train_steps", train_steps)):
            require_int(name, value, minimum=1)  # more than steps is fine: the DDIM sub-sequence stops at all T
        if not acting_noise >= 0:
            raise ValueError(f"acting_noise must be >= 0, got {acting_noise}")
        if record_noise and best_of > 1:
            raise ValueError("record_noise and best_of > 1 exclude each other (best-of-n picks among chains)")
        L, W, _ = self.container
        self.encoder = StateEncoder(self.in_channels, (L, W), channels, embedding)
        if action_mode == "grid":
            self.denoiser = FlatDenoiser(self.num_actions, embedding, hidden)
        else:
            self.denoiser = SetDenoiser(candidate_input_size(self.encoder.out_channels), embedding, hidden)
        if self.prior_scale:
            start_near_zero(self.denoiser.body[-1])
        self.schedule = NoiseSchedule(steps, schedule)
        self.sampler, self.sample_steps, self.eta = sampler, sample_steps, eta
        self.train_sampler, self.train_steps = train_sampler, train_steps
        self.guidance_scale, self.best_of = guidance_scale, best_of
        self.logit_scale, self.clip, self.prediction, self.centre = logit_scale, clip, prediction, centre
        self.acting_noise, self.record_noise = float(acting_noise), record_noise
        if record_noise:
            self.in_keys = [*self.in_keys, "chain_noise"]
            self.out_keys = [*self.out_keys, "chain_noise"]
        self.critic: nn.Module | None = None

    def attach_critic(self, critic: nn.Module | None) -> None:
        """The twin critic used by guidance and best-of-n (kept out of this module's parameters)."""
        object.__setattr__(self, "critic", critic)

    # ------------------------------------------------------------------ the chain
    def condition(self, observation):
        """Encoder outputs: flat condition (N, E) and per-action inputs (candidates mode)."""
        fmap, flat = self.encoder(observation.planes)
        extra = candidate_inputs(fmap, observation, self.container) if self.action_mode == "candidates" else None
        return flat, extra

    def noise_draws(self, sampler: str, steps: int) -> int:
        """Gaussian draws of one chain: x_T and one per noisy reverse step."""
        return 1 + sum(1 for step in self._chain_plan(sampler, steps) if step[-1] > 0)

    def chain(
        self,
        condition: tuple[torch.Tensor, torch.Tensor | None],
        sampler: str,
        steps: int,
        noise: bool | torch.Tensor = True,
        q_values: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Run the reverse chain; returns x_0 (N, A). Differentiable (no torch.no_grad here).
        ``noise``: False (noise-free from x_T = 0), True (fresh Gaussian draws) or the draws
        themselves, (N, :meth:`noise_draws`, A); ``mask``: the feasible actions (N, A), which
        ``centre`` averages over (all actions when None)."""
        flat, extra = condition
        n, device = flat.shape[0], flat.device
        plan = self._chain_plan(sampler, steps)
        prepared = self.denoiser.prepare(flat, torch.tensor([p[0] for p in plan], device=device), extra)
        shape = (n, self.num_actions)
        draws = iter(noise.unbind(1)) if isinstance(noise, torch.Tensor) else None

        def gaussian() -> torch.Tensor:
            return next(draws) if draws is not None else torch.randn(shape, device=device, generator=generator)

        noisy = draws is not None or bool(noise)
        x = gaussian() if noisy else torch.zeros(shape, device=device)
        guidance = self.guidance_scale if q_values is not None else 0.0
        for index, (t, inv_sqrt_a, sqrt_1ma, k_x0, k_x, k_eps, sigma) in enumerate(plan):
            output = self.denoiser(x, prepared, index)
            if self.prediction == "epsilon":
                output = torch.sub(x, output, alpha=sqrt_1ma).mul(inv_sqrt_a)
            x0 = self.denoised(output, mask)
            if sampler == "ddim" and guidance:
                epsilon = torch.sub(x, x0, alpha=1.0 / inv_sqrt_a).mul(1.0 / sqrt_1ma) - guidance * sqrt_1ma * q_values
                x0 = torch.sub(x, epsilon, alpha=sqrt_1ma).mul(inv_sqrt_a)
            if sampler == "ddpm":
                # posterior mean k_x0 * x0 + k_x * x, variance sigma^2 (the paper's eq. 4)
                x = torch.add(x0 * k_x0, x, alpha=k_x)
                if guidance:
                    x = x + (guidance * sigma**2) * q_values
            else:
                # DDIM: x_prev = sqrt(a_prev) x0 + k_eps * epsilon(x0), epsilon re-derived from x0
                epsilon = torch.sub(x, x0, alpha=1.0 / inv_sqrt_a).mul(1.0 / sqrt_1ma)
                x = torch.add(x0 * k_x0, epsilon, alpha=k_eps)
            if noisy and sigma > 0:
                x = x + sigma * gaussian()
        return x

    def denoised(self, estimate: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """The clipped denoised estimate: ``clip * tanh(estimate / clip)`` (a soft clip: a hard
        clamp would zero the actor's gradient wherever it saturates), ``estimate`` centred over
        the feasible actions first with ``centre``."""
        if self.centre:
            weight = torch.ones_like(estimate) if mask is None else mask.to(estimate.dtype)
            mean = (estimate * weight).sum(-1, keepdim=True) / weight.sum(-1, keepdim=True).clamp(min=1)
            estimate = estimate - mean
        return torch.tanh(estimate / self.clip).mul(self.clip)

    def _chain_plan(self, sampler: str, steps: int) -> list[tuple]:
        """Per reverse step, as Python floats: (t, 1/sqrt(a_t), sqrt(1-a_t), k_x0, k_x, k_eps,
        sigma) -- cached, so a step costs no schedule indexing."""
        key = (sampler, steps if sampler == "ddim" else None, self.eta)
        cache = self.__dict__.setdefault("_plans", {})
        if key not in cache:
            schedule = self.schedule
            timesteps = list(range(schedule.steps - 1, -1, -1)) if sampler == "ddpm" else schedule.ddim_timesteps(steps)
            plan = []
            for index, t in enumerate(timesteps):
                a_t = float(schedule.alphas_cumprod[t])
                row = [t, 1 / math.sqrt(a_t), math.sqrt(1 - a_t)]
                if sampler == "ddpm":
                    sigma = math.sqrt(float(schedule.posterior_variance[t])) if t > 0 else 0.0
                    row += [float(schedule.posterior_mean_x0[t]), float(schedule.posterior_mean_xt[t]), 0.0, sigma]
                else:
                    a_prev = float(schedule.alphas_cumprod[timesteps[index + 1]]) if index + 1 < len(timesteps) else 1.0
                    last = index + 1 == len(timesteps)
                    sigma = 0.0 if last else self.eta * math.sqrt(max((1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev), 0.0))
                    row += [math.sqrt(a_prev), 0.0, math.sqrt(max(1 - a_prev - sigma**2, 0.0)), sigma]
                plan.append(tuple(row))
            cache[key] = plan
        return cache[key]

    def denoising_loss(self, td: TensorDictBase, x0: torch.Tensor) -> torch.Tensor:
        """The DDPM loss for targets ``x0`` (N, A) at random steps (on x_0 or on the noise,
        following ``prediction``; the x_0 estimate clipped, and with ``centre`` centred, as in
        the chain), for a flat tensordict."""
        flat, extra = self.condition(self.observe(td))
        t = torch.randint(0, self.schedule.steps, (x0.shape[0],), device=x0.device)
        noise = torch.randn_like(x0)
        output = self.denoiser.predict(self.schedule.add_noise(x0, t, noise), flat, t, extra)
        if self.prediction == "x0":
            return F.mse_loss(self.denoised(output, td.get("action_mask", None)), x0)
        return F.mse_loss(output, noise)

    def chain_noise(self, td: TensorDictBase, n: int, device) -> bool | torch.Tensor:
        """The chain's noise: draws of standard deviation ``acting_noise`` when sampling;
        otherwise none (the noise-free chain), or with ``record_noise`` the stored draws, zeros
        when there are none."""
        if is_random():
            if self.acting_noise == 1.0 and not self.record_noise:
                return True
            return torch.randn(self.noise_shape(n), device=device).mul_(self.acting_noise)
        if not self.record_noise:
            return False
        stored = td.get("chain_noise", None)
        return stored if stored is not None else torch.zeros(self.noise_shape(n), device=device)

    def noise_shape(self, n: int) -> tuple[int, int, int]:
        """(states, draws per chain, actions): the shape of ``chain_noise`` for ``n`` states."""
        return n, self.noise_draws(self.sampler, self.sample_steps), self.num_actions

    def compute(self, td: TensorDictBase, train: bool = False) -> dict[str, torch.Tensor]:
        observation = self.observe(td)
        condition = self.condition(observation)
        flat = condition[0]
        mask = td["action_mask"]
        if train:
            raw = self.chain(condition, self.train_sampler, self.train_steps, mask=mask) * self.logit_scale
            return self.finish(td, observation, raw, flat)
        noise = self.chain_noise(td, flat.shape[0], flat.device)
        q_values = None
        if self.critic is not None and (self.guidance_scale or self.best_of > 1):
            q_values = self.critic_values(td)
        if self.best_of == 1 or self.critic is None:
            raw = self.chain(condition, self.sampler, self.sample_steps, noise, q_values, mask=mask) * self.logit_scale
        else:
            raw = self.best_chain(td, condition, q_values)
        out = self.finish(td, observation, raw, flat)
        if self.record_noise:
            out["chain_noise"] = noise
        return out

    def best_chain(self, td: TensorDictBase, condition, q_values: torch.Tensor) -> torch.Tensor:
        """Best-of-n: the logits of the chain whose best feasible action has the highest Q."""
        chains = self.best_of
        flat, extra = condition
        n = flat.shape[0]
        repeated = (flat.repeat_interleave(chains, 0), None if extra is None else extra.repeat_interleave(chains, 0))
        q_repeated = q_values.repeat_interleave(chains, 0)
        # every chain of best-of-n is noisy: n noise-free chains would be identical
        mask = td["action_mask"].repeat_interleave(chains, 0)
        logits = self.chain(repeated, self.sampler, self.sample_steps, True, q_repeated, mask=mask) * self.logit_scale
        best_action = logits.masked_fill(~mask, -torch.inf).argmax(-1, keepdim=True)
        best = q_repeated.gather(1, best_action).view(n, chains).argmax(1)
        return logits[torch.arange(n, device=best.device) * chains + best]

    def critic_values(self, td: TensorDictBase) -> torch.Tensor:
        """Twin-min Q(s, .) of the attached critic, standardised over the feasible actions."""
        q = self.critic.q_values(td).min(1).values
        mask = td["action_mask"]
        count = mask.sum(-1, keepdim=True).clamp(min=1)
        mean = (q * mask).sum(-1, keepdim=True) / count
        std = (((q - mean) ** 2) * mask).sum(-1, keepdim=True).div(count).sqrt().clamp(min=1e-6)
        return ((q - mean) / std) * mask
