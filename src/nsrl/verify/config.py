"""What is verified: the perturbation model, the bounds, and the property (thesis §6.4.3).

δ-perturbation
--------------
A perturbation bound ``Perturbation(delta=δ, disturbance=W)`` admits every trajectory of
the closed loop (executor order of reference §2.8) in which, at every control step ``t``,

* **observation noise**: the policy reads ``φ(s_t) + e_t`` instead of the features
  ``φ(s_t)``, with ``|e_t,k| ≤ δ`` for every feature ``k``, chosen freely (adversarially) at
  every step. Guards *and* affine mode actions read the noisy features. For the
  axis-aligned atoms ``f ≤ c`` / ``f ≥ c`` of the benchmarks this is dReach's δ-weakening
  of every guard atom: each comparison may be decided as if its value were off by up to
  δ, so a switch may happen up to δ (in feature units) early or late. A linear atom's value
  moves by at most ``δ·‖w‖₁/‖w‖₂``. With ``perturb_start=False`` the start pseudo-mode's
  decision (the initial mode) reads exact features — dReach-style encodings fix the initial
  mode, and the car's start guards ``y ≤ 5.31`` / ``y ≥ 5.31`` have only 0.1 of margin;
* **process disturbance** (optional, ``W ≥ 0``): the state update is
  ``s_{t+1} = step(s_t, a_t) + w_t`` with ``|w_t,i| ≤ W·dt`` for every state component —
  a disturbance of rate at most ``W`` (state units per second) on the flow, the spirit of
  dReach's δ on the ODE right-hand side.

``δ = W = 0`` is the nominal system. Both bounds are in the units of the features / state
components; e.g. for the car δ = 0.1 is 0.1 m on the clearances ``d1``, ``d2`` and on
``x``, ``y``, and 0.1 on ``5θ`` (0.02 rad).

Property
--------
A trajectory is **safe** when its per-step safety error is *zero* at every step it acts
(no penetration at all — stronger and simpler than the success metric's summed error ≤ 0.05,
reference §2.6). With ``check_goal`` (the default) it must also not stop short of the goal:
if the machine enters the end pseudo-mode (or the start mode has no way out), the goal error
at that state must be < 0.1. A trajectory ends when the executor ends it: goal reached
(goal error < 0.01, reference §2.8), end mode, more than ``max_switches`` mode entries
(counting the first), or ``max_steps`` control steps. The last two are the *bounds* of the
bounded check: reaching them is not a violation, but a region is only proved
``safe`` outright when every trajectory from it reaches the goal before the bounds;
otherwise it is ``safe up to the bound``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from nsrl.errors import UserInputError


class VerifyInputError(UserInputError):
    """Bad input to the verifier (negative δ, empty box, policy for another env, ...)."""


def _check_nonneg(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise VerifyInputError(f"{name} must be a finite number, got {value!r}")
    if value < 0:
        raise VerifyInputError(f"{name} must be ≥ 0, got {value}")


@dataclass(frozen=True)
class Perturbation:
    """Admissible perturbations: observation noise ``δ`` and disturbance rate ``W`` (see module doc)."""

    delta: float = 0.0
    disturbance: float = 0.0
    perturb_start: bool = True

    def __post_init__(self) -> None:
        _check_nonneg("delta", self.delta)
        _check_nonneg("disturbance", self.disturbance)

    def step_disturbance(self, dt: float) -> float:
        """Bound on each state component's additive disturbance in one step of size ``dt``."""
        return self.disturbance * dt

    def noise_at(self, at_start: bool) -> float:
        return self.delta if (self.perturb_start or not at_start) else 0.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Bounds:
    """Bounds of the check and the executor's caps (reference §2.8)."""

    max_switches: int
    max_steps: int
    steps_per_mode: int
    dt: float

    def __post_init__(self) -> None:
        for name in ("max_switches", "max_steps", "steps_per_mode"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise VerifyInputError(f"{name} must be a positive integer, got {value!r}")
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise VerifyInputError(f"dt must be a positive number, got {self.dt!r}")

    def to_dict(self) -> dict:
        return asdict(self)
