"""The verification model of an environment: its simulator, written over a number type.

A :class:`VerificationModel` restates one environment's step function, features, safety
and goal conditions against an :mod:`~nsrl.verify.numbers` ``Ops`` object, so the *same*
code evaluates on floats (replay), NumPy arrays (falsification) and Arb balls (proofs).
Constants are imported from the environment module itself, and
``tests/verify/test_models.py`` checks every model against the JAX simulator on random
states (point enclosures contain the simulator's value, random points of a box land in the
box's image): the two cannot drift apart unnoticed.

Safety is given as a list of *margins* ``m_i``: the environment's per-step safety error is
``Σ relu(m_i)``, so a state is safe (zero penetration) exactly when every margin is ≤ 0 and
``max_i m_i`` is the penetration depth of the worst constraint — a signed quantity the
falsifier can climb.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from typing import ClassVar

from nsrl.verify.numbers import Number


class VerificationModel(abc.ABC):
    """Dynamics, features, safety margins and goal error of one environment, generic in ``ops``."""

    #: name of the environment in :mod:`nsrl.envs.registry` this model restates
    env_name: ClassVar[str] = ""
    state_names: ClassVar[tuple[str, ...]] = ()
    feature_names: ClassVar[tuple[str, ...]] = ()
    action_names: ClassVar[tuple[str, ...]] = ()
    param_names: ClassVar[tuple[str, ...]] = ()
    #: names of the initial-state box dimensions (the env's ``init`` noise), e.g. ("x0", "theta0")
    init_names: ClassVar[tuple[str, ...]] = ()
    #: base integration step of the test-time executor
    dt: ClassVar[float] = 0.02
    #: scale of each state component, used to express an additive disturbance per component
    state_scale: ClassVar[tuple[float, ...]] = ()

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def feature_dim(self) -> int:
        return len(self.feature_names)

    # -- the initial set ----------------------------------------------------------------
    @abc.abstractmethod
    def init_ranges(self) -> dict[str, tuple[float, float]]:
        """Ranges of the initial-state noise (``init_names`` → (low, high)), as in ``env.init``."""

    @abc.abstractmethod
    def initial_state(self, ops, init: Mapping[str, Number], params: Mapping[str, Number]) -> list[Number]:
        """The initial state for init-box coordinates ``init`` and episode parameters ``params``."""

    # -- one control step ----------------------------------------------------------------
    @abc.abstractmethod
    def step(self, ops, state: Sequence[Number], action: Sequence[Number],
             params: Mapping[str, Number], dt: float) -> list[Number]:
        """One integration step of size ``dt`` with the *raw* action (the env clips and scales)."""

    @abc.abstractmethod
    def features(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        """The feature vector that guards and mode functions read (``env.features``)."""

    def safety_margins(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        """Signed violations; ``env.safety_error == Σ relu(margin)``. Empty: no safety constraint."""
        del ops, state, params
        return []

    @abc.abstractmethod
    def goal_components(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        """Non-negative goal-error components (``env.goal_error_components``)."""

    def observe(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> tuple[list[Number], list[Number]]:
        """Features and safety margins of one state (models may share work between the two)."""
        return self.features(ops, state, params), self.safety_margins(ops, state, params)

    # -- conveniences ------------------------------------------------------------------
    def safety_error(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> Number:
        total: Number = ops.const(0.0)
        for m in self.safety_margins(ops, state, params):
            total = total + ops.relu(m)
        return total

    def goal_error(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> Number:
        total: Number = ops.const(0.0)
        for g in self.goal_components(ops, state, params):
            total = total + g
        return total

    def worst_margin(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> Number | None:
        """``max_i margin_i`` (> 0: penetration depth), ``None`` without safety constraint."""
        margins = self.safety_margins(ops, state, params)
        if not margins:
            return None
        worst = margins[0]
        for m in margins[1:]:
            worst = ops.maximum(worst, m)
        return worst
