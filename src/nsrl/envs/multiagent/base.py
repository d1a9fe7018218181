"""The multi-agent environment contract: functional JAX simulators with masked agents.

The multi-agent benchmarks of thesis chapter 7 follow the decentralised POMDP of §7.2:
every agent ``i`` has a 2-D position ``x_i``, observes itself (a node observation) and
every other agent through a relational observation ``o_ij``, and all agents share one
per-step loss (the negative reward). Every method is a pure function of arrays, so
``jax.jit``, ``jax.vmap``, ``jax.grad`` and ``jax.lax.scan`` work on all of them.

Conventions
-----------
* A variable number of agents lives in fixed-size arrays of ``max_agents`` slots;
  ``params["agent_mask"]`` marks the real ones. Padded slots never move, never enter the
  loss and never appear as communication partners, so one compiled function serves every
  setting of a task.
* ``params = env.sample_params(key, setting)`` draws everything random about an episode
  (which groups are present, starting positions, goals). ``setting`` is ``None`` for the
  training distribution, a setting name (each task's docstring gives the format;
  ``env.test_settings`` are the original test settings), or an array from
  :meth:`MultiAgentEnv.setting_array`.
* ``state = env.init(params)`` is the ``(max_agents, 2)`` array of positions.
* ``obs = env.observe(key, state, params)``: ``obs.node[i]`` is what agent ``i`` knows of
  itself, ``obs.edge[i, j]`` is its (noisy) observation of agent ``j``. Relative vectors
  point from the observing agent to the observed thing (``x_j − x_i``, ``g_i − x_i``), the
  convention of thesis §7.2/§7.4; the original code used the opposite sign, which the first
  linear layer of any network absorbs.
* ``next_state = env.step(state, action, params)`` applies the raw network output.
* ``env.loss(state, action, next_state, params)`` is the per-step loss ``L_t``; its parts
  are in :meth:`MultiAgentEnv.loss_components`.
* ``env.links(key, params)`` is the ``(N, N)`` boolean matrix of usable communication
  links at one step (``links[i, j]``: receiver ``i`` can hear sender ``j``): real agents
  only, no self-links, and for the noisy-communication variant (thesis §7.7.4) each link
  independently broken with probability ``link_failure`` at every step.
"""

from __future__ import annotations

import abc
import functools
from dataclasses import dataclass, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp

from nsrl.envs.base import Array, EnvError, Params

#: integration step and speed limit of every chapter-7 task (reference §2.1)
DT = 0.1
MAX_SPEED = 2.0


class Observation(NamedTuple):
    """What the agents see at one step."""

    node: Array  # (N, node_dim): agent i's own observation
    edge: Array  # (N, N, edge_dim): agent i's observation of agent j


@dataclass(frozen=True)
class CommDefaults:
    """Training recipe of one task (reference §12)."""

    #: rounds of communication (attention layers) per time step
    rounds: int
    #: degree bound d0: rules of a program, k of hard-attn and dist
    degree_bound: int
    #: "episode": backpropagate through the whole rollout; "step": cut the gradient of the
    #: state at every step, so each step's loss only trains that step's action
    bptt: str
    #: teacher training episodes (the paper's "10k rollouts")
    episodes: int = 10_000
    #: episodes the original code trained the dist baseline for
    dist_episodes: int = 10_000


class MultiAgentEnv(abc.ABC):
    """Base class of the chapter-7 benchmarks. Instances are stateless and hashable."""

    name: str = ""
    max_agents: int = 0
    node_dim: int = 0
    edge_dim: int = 2
    action_dim: int = 0
    horizon: int = 0
    dt: float = DT
    max_speed: float = MAX_SPEED
    #: standard deviation of the noise on relative observations
    noise_std: float = 0.0
    #: the original test settings (``None``: the training distribution)
    test_settings: tuple[str | None, ...] = (None,)
    #: test episodes per test setting
    test_episodes: int = 20
    #: added to the mean per-step loss when it is reported (the plots of thesis Fig. 7-2c
    #: show 10 + loss for unlabeled goals: the number of uncovered goals)
    report_offset: float = 0.0
    comm_defaults: CommDefaults = CommDefaults(rounds=1, degree_bound=1, bptt="episode")
    #: the keys of ``params`` that hold one row per agent slot; :meth:`compact_params` keeps
    #: the rows of real agents only (empty: the task cannot be compacted)
    per_agent_params: tuple[str, ...] = ()

    def __init__(self, *, name: str | None = None, link_failure: float = 0.0,
                 degree_bound: int | None = None) -> None:
        if not 0.0 <= link_failure <= 1.0:  # 1: every link broken (evaluation only; training refuses it)
            raise EnvError(f"link_failure must be in [0, 1], got {link_failure}")
        if name is not None:
            self.name = name
        #: probability that one directed communication link is broken at one step
        self.link_failure = float(link_failure)
        if degree_bound is not None:
            self.comm_defaults = replace(self.comm_defaults, degree_bound=degree_bound)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"

    # -- episodes --------------------------------------------------------------------
    @abc.abstractmethod
    def setting_array(self, setting: str) -> Array:
        """The array form of a named setting (raises :class:`EnvError` on a bad name)."""

    @abc.abstractmethod
    def sample_setting(self, key: Array) -> Array:
        """A setting drawn from the training distribution, in array form."""

    @abc.abstractmethod
    def scene(self, key: Array, setting: Array) -> Params:
        """Draw one episode's starts, goals and masks for a setting in array form."""

    def sample_params(self, key: Array, setting: str | Array | None = None) -> Params:
        """Everything random about one episode: starts, goals, groups and agent mask."""
        k_setting, k_scene = jax.random.split(key)
        if setting is None:
            setting = self.sample_setting(k_setting)
        elif isinstance(setting, str):
            setting = self.setting_array(setting)
        return self.scene(k_scene, setting)

    def init(self, params: Params) -> Array:
        """Positions at the start of the episode, shape ``(max_agents, 2)``."""
        return params["start"]

    # -- dynamics and observations -------------------------------------------------------
    @abc.abstractmethod
    def velocity(self, state: Array, action: Array, params: Params) -> Array:
        """The (unclipped) velocity each agent's action asks for, shape ``(N, 2)``."""

    def step(self, state: Array, action: Array, params: Params) -> Array:
        """Single integrator ``x ← x + dt · clip(u)`` with norm clipping; padding frozen."""
        velocity = clip_norm(self.velocity(state, action, params), self.max_speed)
        moved = state + self.dt * velocity
        return jnp.where(params["agent_mask"][:, None], moved, state)

    @abc.abstractmethod
    def node_observation(self, state: Array, params: Params) -> Array:
        """Each agent's observation of itself, shape ``(N, node_dim)``."""

    def observe(self, key: Array, state: Array, params: Params, noise: Array | None = None) -> Observation:
        """Node observations and relational observations ``o_ij = x_j − x_i + ε``.

        ``noise`` is ε drawn in advance with :meth:`observation_noise` from the same
        ``key`` (then ``key`` is not used): rollouts draw the noise of all steps at once,
        outside their loop over time, and get the same observations.
        """
        relative = state[None, :, :] - state[:, None, :]
        if self.noise_std > 0:
            relative = relative + (self.observation_noise(key, state.shape[0]) if noise is None else noise)
        return Observation(self.node_observation(state, params), relative)

    def observation_noise(self, key: Array, count: int) -> Array:
        """The noise ε of :meth:`observe` for ``count`` agent slots, shape ``(count, count, 2)``."""
        return self.noise_std * jax.random.normal(key, (count, count, 2), jnp.result_type(float))

    def links(self, key: Array, params: Params) -> Array:
        """Usable links at one step: ``links[i, j]`` = receiver i can hear sender j."""
        mask = params["agent_mask"]
        n = mask.shape[0]
        usable = mask[:, None] & mask[None, :] & ~jnp.eye(n, dtype=bool)
        if self.link_failure > 0:
            usable = usable & (jax.random.uniform(key, (n, n)) >= self.link_failure)
        return usable

    # -- loss ----------------------------------------------------------------------------
    @abc.abstractmethod
    def loss_components(self, state: Array, action: Array, next_state: Array,
                        params: Params) -> dict[str, Array]:
        """The named parts of the per-step loss; they sum to :meth:`loss`."""

    def loss(self, state: Array, action: Array, next_state: Array, params: Params) -> Array:
        """Per-step loss ``L_t`` (negative reward of thesis eq. 7.1)."""
        return sum(self.loss_components(state, action, next_state, params).values())

    def compact_params(self, params: Params, count: int) -> Params:
        """``params`` with only the first ``count`` real agents, in slot order.

        Padded slots never influence an episode, so an episode run on the compacted
        parameters is the same episode with ``count`` instead of ``max_agents`` slots (the
        random draws of its noise differ, their distribution does not) — and the cost of a
        step grows with the square of the slot count. ``count`` must be at least the number
        of real agents; it is static (one compiled function per count). Tasks without
        :attr:`per_agent_params` are returned unchanged.
        """
        if count >= self.max_agents or not self.per_agent_params:
            return params
        index = jnp.nonzero(params["agent_mask"], size=count, fill_value=0)[0]
        compacted = dict(params)
        for name in self.per_agent_params:
            compacted[name] = params[name][index]
        return compacted

    def check_setting(self, setting: str | None) -> None:
        """Raise :class:`EnvError` unless ``setting`` is ``None`` or a known setting name."""
        if setting is not None:
            self.setting_array(setting)


# -- shared pieces ------------------------------------------------------------------------
def safe_norm(vectors: Array, axis: int = -1) -> Array:
    """Euclidean norm with a finite (zero) gradient at the zero vector."""
    squared = jnp.sum(vectors * vectors, axis=axis)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def clip_norm(vectors: Array, limit: float) -> Array:
    """Rescale each row so that its norm is at most ``limit`` (reference §2.1)."""
    norms = safe_norm(vectors)[..., None]
    return vectors * (limit / jnp.maximum(norms, limit))


def ramp_penalty(distance: Array, penalty: float, distance_scale: float) -> Array:
    """``max(0, p · (2 − d / d_c))``: 2p at contact, p at d_c, zero beyond 2 d_c."""
    return jnp.maximum(0.0, penalty * (2.0 - distance / distance_scale))


def pairwise_distances(positions: Array) -> Array:
    """``(N, N)`` distances between positions, differentiable everywhere."""
    return safe_norm(positions[:, None, :] - positions[None, :, :])


@functools.partial(jax.jit, static_argnames=("count", "tries"))
def box_formation(key: Array, count: int, center: Array, half_width: float | Array,
                  min_spacing: float | Array, tries: int = 100) -> Array:
    """``count`` points uniform in a square, at least ``min_spacing`` apart (reference §2.1).

    Points are placed one after another by rejection sampling: each point takes the first
    of ``tries`` uniform candidates that keeps the spacing to the points already placed,
    and the last candidate when none does (the original gave up checking after 100 tries
    per point as well). Jitted on its own so that sampling outside ``jit`` compiles the
    placement loop once.
    """
    center = jnp.asarray(center, jnp.float32)
    limit = min_spacing * min_spacing

    def place(carry: tuple[Array, Array], k: Array) -> tuple[tuple[Array, Array], None]:
        points, placed = carry
        candidates = center + jax.random.uniform(k, (tries, 2), minval=-half_width, maxval=half_width)
        squared = jnp.sum((candidates[:, None, :] - points[None, :, :]) ** 2, axis=-1)
        existing = jnp.arange(count) < placed
        fits = jnp.all(jnp.where(existing[None, :], squared >= limit, True), axis=1)
        choice = jnp.where(jnp.any(fits), jnp.argmax(fits), tries - 1)
        points = points.at[placed].set(candidates[choice])
        return (points, placed + 1), None

    start = (jnp.zeros((count, 2), jnp.float32), jnp.zeros((), jnp.int32))
    (points, _), _ = jax.lax.scan(place, start, jax.random.split(key, count))
    return points
