"""Bounded safety verification of state machines under δ-perturbation (thesis §6.4.3).

``verify(machine, env, split, config=VerifyConfig(perturbation=Perturbation(delta=0.1),
max_switches=7))`` answers, for every initial state of a box, *safe* (every admissible
trajectory stays safe, and reaches the goal, within the bounds), *unsafe* (a concrete
counterexample that replays in the JAX simulator and the pure-Python interpreter; whole
boxes are refuted under a fixed adversary) or *unknown*, with the volume fractions of each.

Pieces, bottom up: :mod:`~nsrl.verify.numbers` (float / NumPy / Arb back-ends),
:mod:`~nsrl.verify.models` (each environment restated over a number type),
:mod:`~nsrl.verify.guards` (switching over enclosures), :mod:`~nsrl.verify.reach`
(interval reachability: may- and must-analysis), :mod:`~nsrl.verify.affine` (zonotope
proofs for long oscillating horizons, ``enclosure="affine"``), :mod:`~nsrl.verify.falsify` (adversarial
simulation), :mod:`~nsrl.verify.replay` (counterexamples), :mod:`~nsrl.verify.search` (the
box-splitting driver) and :mod:`~nsrl.verify.report`. The δ-perturbation and the property
are defined in :mod:`~nsrl.verify.config`.
"""

from nsrl.verify.config import Bounds, Perturbation, VerifyInputError
from nsrl.verify.models import model_for, model_names
from nsrl.verify.numbers import Box
from nsrl.verify.replay import Counterexample
from nsrl.verify.report import SAFE, SAFE_TO_BOUND, UNKNOWN, UNSAFE, VerificationReport
from nsrl.verify.search import VerifyConfig, default_box, verify

__all__ = [
    "Bounds", "Box", "Counterexample", "Perturbation", "SAFE", "SAFE_TO_BOUND", "UNKNOWN", "UNSAFE",
    "VerificationReport", "VerifyConfig", "VerifyInputError", "default_box", "model_for", "model_names", "verify",
]
