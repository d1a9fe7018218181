"""EM over the teacher's segments: which mode generated each segment (thesis §5.5.5).

The latent μ_{k,i} is the mode that produced segment (k, i). Each mode's simple function is
a Gaussian N(α_m, σ²_m) over the segment's constant action. The E-step computes
p(μ_{k,i} = m) from the action likelihood (first factor of eq. 5.11; like the authors'
code, reference §2.2, the duration factor is left out and the variance is floored at 0.2 so
that a mode fitted to one segment cannot swallow everything); the M-step is the weighted
maximum-likelihood update of eq. 5.12 in its closed form, eqs. 5.14–5.15, with each
segment also weighted by its teacher's quality w_k.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

VARIANCE_FLOOR = 0.2


@dataclass
class ModeGaussians:
    """Per-mode Gaussians over constant actions, and mixture weights."""

    mean: np.ndarray  # (M, A)
    var: np.ndarray  # (M, A)
    prior: np.ndarray  # (M,)


def sign_patterns(actions: np.ndarray, weights: np.ndarray) -> list[tuple[int, ...]]:
    """Action sign patterns of the segments, most frequent (by weight) first."""
    counts: Counter = Counter()
    for a, w in zip(actions, weights):
        counts[tuple(int(v) for v in np.where(a >= 0, 1, -1))] += float(w)
    return [p for p, _ in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))]


def init_modes(actions: np.ndarray, weights: np.ndarray, num_modes: int, rng: np.random.Generator,
               patterns: list[tuple[int, ...]] | None = None) -> ModeGaussians:
    """Initial means from the most frequent action sign patterns (reference §2.2).

    Each pattern's mean is the weighted mean of the segments showing it; missing modes are
    filled with the actions of randomly chosen segments. ``patterns`` picks other patterns
    than the ``num_modes`` most frequent ones (for EM restarts).
    """
    signs = [tuple(int(v) for v in np.where(a >= 0, 1, -1)) for a in actions]
    if patterns is None:
        patterns = sign_patterns(actions, weights)[:num_modes]
    means = []
    for p in patterns:
        member = np.array([s == p for s in signs])
        w = weights[member]
        means.append((actions[member] * w[:, None]).sum(0) / max(w.sum(), 1e-12))
    while len(means) < num_modes:
        means.append(actions[rng.integers(len(actions))] + rng.normal(0, 0.5, actions.shape[1]))
    n_act = actions.shape[1]
    return ModeGaussians(np.array(means), np.ones((num_modes, n_act)), np.full(num_modes, 1.0 / num_modes))


def e_step(actions: np.ndarray, modes: ModeGaussians) -> np.ndarray:
    """p(μ = m | H) for every segment (thesis eq. 5.11, action factor), shape (N, M)."""
    var = np.maximum(modes.var, VARIANCE_FLOOR)  # (M, A)
    diff = actions[:, None, :] - modes.mean[None, :, :]  # (N, M, A)
    log_lik = -0.5 * np.sum(diff ** 2 / var + np.log(2 * np.pi * var), axis=-1)
    log_post = log_lik + np.log(np.maximum(modes.prior, 1e-12))[None, :]
    log_post -= log_post.max(axis=1, keepdims=True)
    post = np.exp(log_post)
    return post / post.sum(axis=1, keepdims=True)


def m_step(actions: np.ndarray, weights: np.ndarray, resp: np.ndarray, previous: ModeGaussians) -> ModeGaussians:
    """Weighted closed-form update (thesis eqs. 5.14, 5.15; diagonal covariance).

    A mode that receives no weight keeps its previous parameters.
    """
    r = resp * weights[:, None]  # (N, M)
    total = r.sum(axis=0)  # (M,)
    empty = total < 1e-9
    safe_total = np.where(empty, 1.0, total)
    mean = (r.T @ actions) / safe_total[:, None]  # eq. 5.14
    diff = actions[:, None, :] - mean[None, :, :]
    var = np.einsum("nm,nma->ma", r, diff ** 2) / safe_total[:, None]  # eq. 5.15
    mean = np.where(empty[:, None], previous.mean, mean)
    var = np.where(empty[:, None], previous.var, var)
    prior = total / max(total.sum(), 1e-12)
    return ModeGaussians(mean, var, np.maximum(prior, 1e-6) / np.maximum(prior, 1e-6).sum())


def fit_modes(actions: np.ndarray, weights: np.ndarray, num_modes: int, iterations: int,
              rng: np.random.Generator, init: ModeGaussians | None = None) -> tuple[ModeGaussians, np.ndarray]:
    """Run EM; returns the mode Gaussians and the final responsibilities (N, M)."""
    modes = init if init is not None else init_modes(actions, weights, num_modes, rng)
    resp = e_step(actions, modes)
    for _ in range(iterations):
        modes = m_step(actions, weights, resp, modes)
        resp = e_step(actions, modes)
    return modes, resp
