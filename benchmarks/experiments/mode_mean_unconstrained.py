"""Adaptive teaching whose modes average the teacher's unconstrained plan parameters.

The teacher's actions are a = 5·tanh(u) (:mod:`nsrl.learn.loopfree`). EM's M-step (thesis
eq. 5.14) averages a, so a few partial pushes drag a bang-bang mode inside the limit: the
acrobot's learned torques are ±4.1 of ±5. Here the M-step's mean is 5·tanh(Σ r·u / Σ r)
instead, with eq. 5.15's variance taken around it; the E-step is unchanged. The library is
patched from outside; it keeps eq. 5.14.

With ``--median`` first, the mode's action is instead the responsibility-weighted median
of the segments' actions (robust to the partial pushes, and to saturated u, which the
unconstrained mean is not).

Usage: python benchmarks/experiments/mode_mean_unconstrained.py [--median] ENV SEED OUT_POLICY
prints train and test success over 1000 rollouts each;
python benchmarks/experiments/mode_mean_unconstrained.py [--median] bench ARGS... runs
``nsrl bench control ARGS...`` with the patched M-step (BENCHMARKS.md, issue 4, session 11).
"""

from __future__ import annotations

import sys

import numpy as np
from fit_report import fit_and_report

from nsrl.learn import em
from nsrl.learn.loopfree import ACTION_LIMIT

_m_step = em.m_step


def m_step_unconstrained(actions: np.ndarray, weights: np.ndarray, resp: np.ndarray,
                         previous: em.ModeGaussians) -> em.ModeGaussians:
    """eq. 5.14 in u = artanh(a/5), mapped back to actions; eq. 5.15 around that mean."""
    prior = _m_step(actions, weights, resp, previous).prior
    r = resp * weights[:, None]
    total = r.sum(axis=0)
    empty = total < 1e-9
    safe = np.where(empty, 1.0, total)[:, None]
    u = np.arctanh(np.clip(actions / ACTION_LIMIT, -1 + 1e-6, 1 - 1e-6))
    mean = np.where(empty[:, None], previous.mean, ACTION_LIMIT * np.tanh((r.T @ u) / safe))
    var = np.einsum("nm,nma->ma", r, (actions[:, None, :] - mean[None]) ** 2) / safe
    return em.ModeGaussians(mean, np.where(empty[:, None], previous.var, var), prior)


def m_step_median(actions: np.ndarray, weights: np.ndarray, resp: np.ndarray,
                  previous: em.ModeGaussians) -> em.ModeGaussians:
    """Each mode's action: the weighted median of the segments' actions (per action
    dimension, weights r·w); eq. 5.15's variance around it."""
    prior = _m_step(actions, weights, resp, previous).prior
    r = resp * weights[:, None]
    total = r.sum(axis=0)
    empty = total < 1e-9
    mean = np.array(previous.mean, dtype=float)
    for m in np.nonzero(~empty)[0]:
        for a in range(actions.shape[1]):
            order = np.argsort(actions[:, a], kind="stable")
            cum = np.cumsum(r[order, m])
            mean[m, a] = actions[order[np.searchsorted(cum, 0.5 * cum[-1])], a]
    safe = np.where(empty, 1.0, total)[:, None]
    var = np.einsum("nm,nma->ma", r, (actions[:, None, :] - mean[None]) ** 2) / safe
    return em.ModeGaussians(mean, np.where(empty[:, None], previous.var, var), prior)


def main(argv: list[str]) -> None:
    median = argv[:1] == ["--median"]
    argv = argv[1:] if median else argv
    # fit_modes looks the name up in its module
    em.m_step = m_step_median if median else m_step_unconstrained
    if argv[:1] == ["bench"]:
        from nsrl.cli import main as cli_main

        raise SystemExit(cli_main(["bench", "control", *argv[1:]]))
    env_name, seed, out = argv
    fit_and_report(env_name, int(seed), out)


if __name__ == "__main__":
    main(sys.argv[1:])
