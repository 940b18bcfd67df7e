"""DDIM sampling through LeRobot's conditional U-Net with the per-step work hoisted out of the loop.

LeRobot's ``DiffusionModel.conditional_sample`` calls ``unet(x, t, global_cond)`` and
``DDIMScheduler.step`` once per denoising step. Inside the U-Net, every residual block turns the
conditioning ``c = [e(t), g]`` (diffusion-step embedding ``e(t)``, global conditioning ``g``) into
its FiLM scale and bias with ``Linear(Mish(c))``. Both factors of that map are known before the
loop: ``g`` is the same at every step, and the step values ``t_0 > t_1 > ... > t_{S-1}`` are fixed
by the scheduler. Mish acts per entry and a linear map splits over the concatenation, so with
``W = [W_e | W_g]``::

    Linear(Mish([e(t), g])) = W_e Mish(e(t)) + (W_g Mish(g) + b)

and :func:`ddim_sample` computes the first term for all S steps and the second for all rows once,
then runs only the convolutional trunk per step (1x1 convolutions as matrix products). The DDIM
update (Song et al. 2021, eq. 12, eta = 0) is applied in closed form with the scheduler's own
``alphas_cumprod``::

    x0 = (x - sqrt(1 - a_t) eps) / sqrt(a_t)     (epsilon prediction; eps = the U-Net's output)
    eps = (x - sqrt(a_t) x0) / sqrt(1 - a_t)     (sample prediction; x0 = the U-Net's output)
    x0 <- clamp(x0, -r, r)                       (clip_sample, range r)
    x_prev = sqrt(a_prev) x0 + sqrt(1 - a_prev) eps

with ``a_prev`` the cumulative alpha of ``t - T_train // S`` (``final_alpha_cumprod`` below 0).
The result equals LeRobot's loop to float rounding (tested against it). Only the network's
weights are read, so the trained and averaged (EMA) copies both sample through it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot.policies.diffusion.modeling_diffusion import (
    DiffusionConditionalResidualBlock1d,
    DiffusionConditionalUnet1d,
    DiffusionConv1dBlock,
)

from hclm_lerobot.errors import ConfigError

__all__ = ["ddim_coefficients", "ddim_sample", "supports_fast_ddim"]


def supports_fast_ddim(scheduler: object) -> bool:
    """Whether :func:`ddim_sample` reproduces ``scheduler``: diffusers' DDIM without thresholding,
    predicting epsilon or the sample (eta = 0 is what ``DDIMScheduler.step`` defaults to)."""
    from diffusers import DDIMScheduler

    cfg = getattr(scheduler, "config", None)
    return (
        isinstance(scheduler, DDIMScheduler)
        and not cfg.thresholding
        and cfg.prediction_type in ("epsilon", "sample")
    )


def ddim_coefficients(scheduler, num_inference_steps: int) -> tuple[Tensor, Tensor, Tensor]:
    """``(t, a_t, a_prev)``: the S step values (descending) and their cumulative alphas.

    ``t`` are ``scheduler.timesteps`` after ``set_timesteps(num_inference_steps)``; ``a_t =
    alphas_cumprod[t]``, ``a_prev = alphas_cumprod[t - T_train // S]`` or ``final_alpha_cumprod``
    where that index is negative (diffusers' ``DDIMScheduler.step``).
    """
    scheduler.set_timesteps(num_inference_steps)
    t = scheduler.timesteps.to(torch.long)
    alphas = scheduler.alphas_cumprod.to(torch.float32)
    prev = t - scheduler.config.num_train_timesteps // scheduler.num_inference_steps
    final = torch.as_tensor(scheduler.final_alpha_cumprod, dtype=torch.float32)
    a_prev = torch.where(prev >= 0, alphas[prev.clamp(min=0)], final)
    return t, alphas[t], a_prev


def _conv1x1(conv: nn.Conv1d, x: Tensor) -> Tensor:
    """A kernel-1 ``Conv1d`` as the matrix product ``W x + b`` over ``(N, C, L)``."""
    n, c, length = x.shape
    y = torch.addmm(conv.bias, x.transpose(1, 2).reshape(n * length, c), conv.weight[:, :, 0].t())
    return y.reshape(n, length, -1).transpose(1, 2)


def _residual(conv: nn.Module, x: Tensor) -> Tensor:
    return x if isinstance(conv, nn.Identity) else _conv1x1(conv, x)


def _conv_block(block: DiffusionConv1dBlock, x: Tensor) -> Tensor:
    conv, norm, _ = block.block
    x = F.conv1d(x, conv.weight, conv.bias, padding=conv.padding)
    return F.mish(F.group_norm(x, norm.num_groups, norm.weight, norm.bias, norm.eps))


def _film_terms(unet: DiffusionConditionalUnet1d, t: Tensor, global_cond: Tensor) -> list[Tensor]:
    """Per residual block (in forward order), its FiLM output for every step and row: ``(S, N, C')``."""
    step_embed = unet.diffusion_step_encoder(t.to(global_cond.device))  # (S, E)
    e, g = F.mish(step_embed), F.mish(global_cond)
    dim_e = step_embed.shape[-1]
    terms = []
    for block in _residual_blocks(unet):
        linear = block.cond_encoder[1]
        w = linear.weight
        per_step = e @ w[:, :dim_e].t()  # (S, C')
        per_row = torch.addmm(linear.bias, g, w[:, dim_e:].t())  # (N, C')
        terms.append(per_step[:, None, :] + per_row[None])
    return terms


def _residual_blocks(unet: DiffusionConditionalUnet1d) -> list[DiffusionConditionalResidualBlock1d]:
    blocks = []
    for resnet, resnet2, _ in unet.down_modules:
        blocks += [resnet, resnet2]
    blocks += list(unet.mid_modules)
    for resnet, resnet2, _ in unet.up_modules:
        blocks += [resnet, resnet2]
    return blocks


def _res_block(block: DiffusionConditionalResidualBlock1d, x: Tensor, film: Tensor) -> Tensor:
    """``DiffusionConditionalResidualBlock1d.forward`` with its FiLM output ``film (N, C')`` given."""
    out = _conv_block(block.conv1, x)
    if block.use_film_scale_modulation:
        c = block.out_channels
        out = film[:, :c, None] * out + film[:, c:, None]
    else:
        out = out + film[:, :, None]
    return _conv_block(block.conv2, out) + _residual(block.residual_conv, x)


def _trunk(unet: DiffusionConditionalUnet1d, x: Tensor, films: list[Tensor]) -> Tensor:
    """``DiffusionConditionalUnet1d.forward`` on ``x (N, D, H)`` (channels first) with the FiLM
    outputs of one step given, in the order of :func:`_residual_blocks`."""
    film = iter(films)
    skips = []
    for resnet, resnet2, downsample in unet.down_modules:
        x = _res_block(resnet2, _res_block(resnet, x, next(film)), next(film))
        skips.append(x)
        x = downsample(x)
    for mid in unet.mid_modules:
        x = _res_block(mid, x, next(film))
    for resnet, resnet2, upsample in unet.up_modules:
        x = torch.cat((x, skips.pop()), dim=1)
        x = upsample(_res_block(resnet2, _res_block(resnet, x, next(film)), next(film)))
    block, out = unet.final_conv
    return _conv1x1(out, _conv_block(block, x)) if out.kernel_size == (1,) else out(_conv_block(block, x))


def ddim_sample(
    unet: DiffusionConditionalUnet1d, scheduler, num_inference_steps: int, noise: Tensor, global_cond: Tensor
) -> Tensor:
    """Denoise ``noise (N, H, D)`` into ``N`` chunks conditioned on ``global_cond (N, G)`` (module docstring).

    Raises:
        ConfigError: a scheduler this closed form does not reproduce (:func:`supports_fast_ddim`), or
            a ``global_cond`` whose rows do not match the noise.
    """
    if not supports_fast_ddim(scheduler):
        raise ConfigError(f"ddim_sample reproduces diffusers' DDIM (epsilon or sample prediction), not {type(scheduler).__name__}.")
    if global_cond.shape[0] != noise.shape[0]:
        raise ConfigError(f"global_cond has {global_cond.shape[0]} rows for {noise.shape[0]} noise chunks.")
    cfg = scheduler.config
    t, a_t, a_prev = (v.to(noise.device, noise.dtype) if v.is_floating_point() else v for v in ddim_coefficients(scheduler, num_inference_steps))
    films = _film_terms(unet, t, global_cond)
    x = noise.transpose(1, 2)  # (N, D, H): the trunk's layout for the whole loop
    for s in range(len(t)):
        out = _trunk(unet, x, [f[s] for f in films])
        sa, sb = a_t[s].sqrt(), (1 - a_t[s]).sqrt()
        if cfg.prediction_type == "epsilon":
            eps, x0 = out, (x - sb * out) / sa
        else:
            x0, eps = out, (x - sa * out) / sb
        if cfg.clip_sample:
            x0 = x0.clamp(-cfg.clip_sample_range, cfg.clip_sample_range)
        x = a_prev[s].sqrt() * x0 + (1 - a_prev[s]).sqrt() * eps
    return x.transpose(1, 2)
