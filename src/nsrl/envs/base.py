"""The environment contract: functional, batched, differentiable simulators in JAX.

Every benchmark is a subclass of :class:`Env` whose methods are pure functions of arrays,
so ``jax.jit``, ``jax.vmap``, ``jax.grad`` and ``jax.lax.scan`` work on all of them. The
same definitions serve the learners (gradients through rollouts), the Gymnasium adapter,
evaluation and the verifier.

Conventions
-----------
* ``state`` is a flat ``float`` array of shape ``(state_dim,)``.
* ``params`` is a dict of arrays: physical parameters of one episode (for the car, the gap
  ``d``). :meth:`Env.sample_params` draws them for a named split.
* ``action`` is the *raw* policy output, each component in ``[-5, 5]`` as in the original
  benchmarks; :meth:`Env.step` maps it to physical controls (clipping, scaling, or the
  proportional controllers of the quadcopter and swimmer).
* ``safety_error`` is a per-step, non-negative penetration summed over a rollout;
  ``goal_error`` is the non-negative sum of goal components at a state. A rollout succeeds
  when summed safety error ≤ 0.05 and final goal error < 0.1 (reference §2.6).
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Union

import jax
import jax.numpy as jnp

from nsrl.errors import UserInputError

Array = jax.Array
Params = dict[str, Array]
SplitSpec = Union[str, Mapping[str, Any]]

SUCCESS_SAFETY_MAX = 0.05
SUCCESS_GOAL_MAX = 0.1
GOAL_REACHED_TOL = 0.01


class EnvError(UserInputError):
    """Raised for bad environment input: unknown split, impossible range, unknown param."""


@dataclass(frozen=True)
class EvalCaps:
    """Test-time caps of the closed-loop executor (reference §2.8, §3.9)."""

    max_switches: int
    steps_per_mode: int
    max_steps: int


@dataclass(frozen=True)
class LearnDefaults:
    """Synthesis settings of one benchmark (reference §3.9)."""

    num_modes: int
    num_segments: int
    steps_per_segment: int
    guard_depth: int
    time_weight: float = 0.0
    #: weight of ``Env.objective`` (the authors' per-step shaping term) in the learner's task
    #: loss; 1 is the authors' loss, 0 drops the shaping term
    objective_weight: float = 1.0
    affine_modes: bool = False
    #: ``nsrl train`` settings of this benchmark that differ from the library's: (field of
    #: ``AdaptiveConfig``, value) pairs, ``"teacher.<field>"`` for the teacher's (e.g. its
    #: ``method``); applied by ``AdaptiveConfig.for_env``
    budget: tuple[tuple[str, Any], ...] = ()


class Env(abc.ABC):
    """Base class of every single-agent benchmark.

    Subclasses set the class attributes below and implement the abstract pure functions.
    Instances hold no mutable state, so one instance can be shared and closed over by
    jitted functions.
    """

    name: str = ""
    #: Gymnasium id under which the adapter registers this env (e.g. "nsrl/Car-v0")
    gym_id: str = ""
    state_names: tuple[str, ...] = ()
    feature_names: tuple[str, ...] = ()
    #: features that measure a free distance to an obstacle (0 = touching); a guard
    #: ``f ≤ c`` on one is tightened after learning (:mod:`nsrl.learn.clearance`)
    clearance_features: tuple[str, ...] = ()
    action_names: tuple[str, ...] = ()
    #: base integration step used at test time
    dt: float = 0.02
    #: the teacher's largest integration step Δ_max (thesis §5.5.1)
    max_dt: float = 0.1
    #: "infinite" systems succeed by staying safe for a duration (goal error = time left)
    infinite: bool = False
    splits: Mapping[str, Mapping[str, tuple[float, float]]] = {}
    caps: EvalCaps = EvalCaps(max_switches=100, steps_per_mode=100, max_steps=10_000)
    learn_defaults: LearnDefaults = LearnDefaults(2, 8, 20, 1)

    # -- sizes -------------------------------------------------------------------------
    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def feature_dim(self) -> int:
        return len(self.feature_names)

    @property
    def action_dim(self) -> int:
        return len(self.action_names)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(next(iter(self.splits.values())).keys())

    # -- parameters ----------------------------------------------------------------------
    def resolve_split(self, split: SplitSpec,
                      overrides: Mapping[str, Any] | None = None) -> dict[str, tuple[float, float]]:
        """Turn a split name or a user range into ``{param: (low, high)}``.

        ``split`` is ``"train"``, ``"test"``, or a mapping from parameter names to a
        number (fixed value) or a ``(low, high)`` pair; parameters the mapping leaves out
        take their training range. ``overrides``, a mapping of the same form, then replaces
        just the parameters it names: ``resolve_split("test", {"d": 11.2})``.
        """
        if overrides:
            fixed = self.resolve_split(overrides)
            return {**self.resolve_split(split), **{name: fixed[name] for name in overrides}}
        if isinstance(split, str):
            if split not in self.splits:
                raise EnvError(
                    f"unknown split {split!r} for env {self.name!r}; "
                    f"known: {', '.join(sorted(self.splits))}"
                )
            return dict(self.splits[split])
        ranges = dict(self.splits["train"])
        for key, value in split.items():
            if key not in ranges:
                raise EnvError(
                    f"unknown parameter {key!r} for env {self.name!r}; "
                    f"known: {', '.join(ranges)}"
                )
            if isinstance(value, (int, float)):
                low = high = float(value)
            else:
                try:
                    low, high = (float(v) for v in value)
                except (TypeError, ValueError) as exc:
                    raise EnvError(f"parameter {key!r}: expected a number or (low, high)") from exc
            if not (low <= high) or not all(map(_finite, (low, high))):
                raise EnvError(f"parameter {key!r}: impossible range [{low}, {high}]")
            ranges[key] = (low, high)
        return ranges

    def sample_params(self, key: Array, split: SplitSpec = "train") -> Params:
        """Draw one episode's parameters uniformly from the split's ranges."""
        ranges = self.resolve_split(split)
        keys = jax.random.split(key, len(ranges))
        return {
            name: jax.random.uniform(k, (), minval=low, maxval=high)
            for k, (name, (low, high)) in zip(keys, ranges.items())
        }

    def sample_params_batch(self, key: Array, split: SplitSpec, n: int) -> Params:
        """``n`` independent parameter draws, stacked on a leading axis."""
        return jax.vmap(lambda k: self.sample_params(k, split))(jax.random.split(key, n))

    # -- dynamics --------------------------------------------------------------------------
    @abc.abstractmethod
    def init(self, key: Array, params: Params) -> Array:
        """Sample the initial state of an episode with the given parameters."""

    @abc.abstractmethod
    def step(self, state: Array, action: Array, params: Params, dt: Array | float | None = None) -> Array:
        """Advance one integration step of size ``dt`` (default: the base step)."""

    @abc.abstractmethod
    def features(self, state: Array, params: Params) -> Array:
        """The feature vector that guards and mode functions read."""

    @abc.abstractmethod
    def safety_error(self, state: Array, params: Params) -> Array:
        """Non-negative safety violation at one state (summed over a rollout)."""

    @abc.abstractmethod
    def goal_error_components(self, state: Array, params: Params) -> Array:
        """Non-negative goal error components at a state; all zero at the goal."""

    def goal_error(self, state: Array, params: Params) -> Array:
        """Summed goal error at a state."""
        return jnp.sum(self.goal_error_components(state, params))

    def is_infinite(self, params: Params) -> Array:
        """Whether this episode is "infinite" (reference §1).

        An infinite episode succeeds by staying safe for a duration, and the executor
        ignores transitions into ``end``. Defaults to the class attribute; the quadcopters
        override it (finite at train, infinite at test).
        """
        del params
        return jnp.asarray(self.infinite)

    def objective(self, state: Array, params: Params) -> Array:
        """Extra per-step shaping term of the teacher's objective (reference §2.1)."""
        del state, params
        return jnp.zeros(())

    # -- conveniences ------------------------------------------------------------------
    def feature_index(self, name_or_index: str | int) -> int:
        """Resolve a feature name (or index) to its index; raises on unknown features."""
        if isinstance(name_or_index, int):
            if not 0 <= name_or_index < self.feature_dim:
                raise EnvError(
                    f"feature index {name_or_index} out of range for env {self.name!r} "
                    f"({self.feature_dim} features)"
                )
            return name_or_index
        try:
            return self.feature_names.index(name_or_index)
        except ValueError:
            raise EnvError(
                f"unknown feature {name_or_index!r} for env {self.name!r}; "
                f"known: {', '.join(self.feature_names)}"
            ) from None


def _finite(value: float) -> bool:
    return value == value and value not in (float("inf"), float("-inf"))
