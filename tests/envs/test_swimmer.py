"""Swimmer (reference §3.8): the MJCF, the CPU MuJoCo steps and the MJX model behind their
gradient, jit/vmap/grad, the link-length interpolation of the MJX model, the proportional
controller, divergence, and the splits.

Compiling an MJX step with its gradient takes about three minutes on one core of the 2-core
machine (170 s of XLA compilation, measured 2026-12-18), so jit, vmap, grad and the agreement
with a plain CPU MuJoCo loop are checked by one compiled function.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from env_contract import assert_deterministic, assert_splits_sample_within_ranges
from mujoco import mjx

from nsrl.envs import EnvError, make
from nsrl.envs.swimmer import FRAME_SKIP, _simulate, mjx_model, mujoco_model, simulate

CONTROL_STEPS = 8


@pytest.fixture(scope="module")
def env():
    return make("swimmer")


def test_mjcf_is_the_reference_model():
    for length in (1.0, 0.75):
        m = mujoco_model(length)
        assert (m.nq, m.nv, m.nu, m.nbody) == (6, 6, 3, 5)
        assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
        assert (m.opt.timestep, m.opt.density, m.opt.viscosity) == (0.01, 4000.0, 0.1)
        np.testing.assert_allclose(m.actuator_gear[:, 0], 150.0)
        np.testing.assert_allclose(m.actuator_ctrlrange, [[-1.0, 1.0]] * 3)
        np.testing.assert_allclose(m.jnt_range[3:], [[-math.radians(100), math.radians(100)]] * 3)
        np.testing.assert_allclose(m.dof_armature, 0.1)
        np.testing.assert_allclose(m.geom_size[:, :2], [[0.1, length / 2]] * 4)
        capsule = 1000.0 * (math.pi * 0.1**2 * length + 4.0 / 3.0 * math.pi * 0.1**3)
        np.testing.assert_allclose(m.body_mass[1:], capsule, rtol=1e-6)
        np.testing.assert_allclose(m.body_pos[2:, 0], [length, -length, -length])  # links chained


def test_interpolated_model_is_exact_at_nodes_and_in_geometry_between_them():
    for length, rtol_derived in ((0.75, 1e-6), (0.9, 0.05)):
        direct = mjx.put_model(mujoco_model(length))
        blended = mjx_model(length)
        for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(direct)[0], jax.tree_util.tree_leaves(blended)):
            name = jax.tree_util.keystr(path)
            a, b = np.asarray(a), np.asarray(b)
            if a.dtype.kind != "f" or a.size == 0:
                np.testing.assert_array_equal(a, b, err_msg=name)
            elif "invweight" in name or "acc0" in name:  # rational in the length, not cubic
                np.testing.assert_allclose(b, a, rtol=rtol_derived, atol=1e-6, err_msg=name)
            else:
                np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6, err_msg=name)


def test_splits_determinism_and_controller(env):
    assert_splits_sample_within_ranges(env)
    assert_deterministic(env, "test")
    state = jnp.zeros(12).at[3:6].set(jnp.array([0.5, -0.2, 0.0]))
    # Target angles -0.4 a; motor control -(q + 0.4 a) clipped to [-1, 1].
    np.testing.assert_allclose(env.controls(state, jnp.array([1.0, 0.0, -5.0])), [-0.9, 0.2, 1.0], rtol=1e-6)
    params = {"link_length": jnp.float32(1.0), "distance": jnp.float32(8.0)}
    assert float(env.goal_error(jnp.zeros(12).at[0].set(3.0), params)) == pytest.approx(5.0)
    moving_back = jnp.zeros(12).at[1].set(1.5).at[6].set(-2.0)
    assert float(env.objective(moving_back, params)) == pytest.approx(0.1 * 2.0 + 0.1 * 0.5)


def cpu_rollout(length: float, state: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The same control steps with CPU MuJoCo and the authors' controller."""
    model = mujoco_model(length)
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = state[:6], state[6:]
    out = []
    for a in actions:
        data.ctrl[:] = np.clip(-(data.qpos[3:6] + 0.4 * a), -1.0, 1.0)
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(model, data)
        out.append(np.concatenate([data.qpos, data.qvel]))
    return np.stack(out)


def test_steps_are_cpu_mujoco_and_jit_vmap_grad_work(env):
    rng = np.random.default_rng(0)
    lengths = np.array([1.0, 0.75, 0.9], dtype=np.float32)
    scales = np.array([5.0, 5.0, 2.0])  # off the interpolation nodes, stay clear of joint limits
    actions = (rng.uniform(-1.0, 1.0, (3, CONTROL_STEPS, 3)) * scales[:, None, None]).astype(np.float32)
    params = {"link_length": jnp.asarray(lengths), "distance": jnp.full(3, 8.0)}
    states = jax.vmap(env.init)(jax.random.split(jax.random.PRNGKey(0), 3), params)

    def loss(acts, state, p):
        def body(s, a):
            s = env.step(s, a, p)
            return s, s

        final, trajectory = jax.lax.scan(body, state, acts)
        return final[0] + jnp.sum(jax.vmap(env.objective, in_axes=(0, None))(trajectory, p)), trajectory

    fn = jax.jit(jax.vmap(jax.value_and_grad(loss, has_aux=True)))
    (values, trajectories), grads = fn(jnp.asarray(actions), states, params)
    for i, length in enumerate(lengths):
        expected = cpu_rollout(float(length), np.asarray(states[i], np.float64), actions[i].astype(np.float64))
        # The steps are MuJoCo's own; only the float32 state between control steps differs.
        np.testing.assert_allclose(np.asarray(trajectories[i]), expected, rtol=1e-5, atol=1e-5)
    assert np.abs(np.asarray(trajectories[:, -1, 3:6])).max() > 0.2  # the joints really moved
    grads = np.asarray(grads)
    assert np.all(np.isfinite(grads)) and np.abs(grads).max() > 0.0
    # Central difference along the gradient, with the same compiled function.
    h = 0.05
    direction = grads / np.linalg.norm(grads.reshape(3, -1), axis=1)[:, None, None]
    plus = fn(jnp.asarray(actions + h * direction), states, params)[0][0]
    minus = fn(jnp.asarray(actions - h * direction), states, params)[0][0]
    np.testing.assert_allclose((plus - minus) / (2 * h), np.linalg.norm(grads.reshape(3, -1), axis=1), rtol=0.05)


def test_mjx_model_behind_the_gradient_agrees_with_cpu_mujoco(env):
    """The gradient is MJX's; its forward step must be the CPU step it differentiates."""
    rng = np.random.default_rng(1)
    n = 12
    lengths = jnp.asarray(rng.choice([1.0, 0.75, 0.9], n), jnp.float32)
    states = jnp.asarray(np.concatenate([rng.uniform(-0.5, 0.5, (n, 6)), rng.uniform(-2, 2, (n, 6))], 1),
                         jnp.float32)
    ctrls = jnp.asarray(rng.uniform(-1, 1, (n, 3)), jnp.float32)
    dts = jnp.asarray(rng.uniform(0.01, 0.08, n), jnp.float32)
    cpu = jax.jit(jax.vmap(simulate))(states, ctrls, lengths, dts)
    mjx_step = jax.jit(jax.vmap(_simulate))(states, ctrls, lengths, dts)
    np.testing.assert_allclose(np.asarray(mjx_step), np.asarray(cpu), rtol=1e-4, atol=2e-4)
    assert np.abs(np.asarray(cpu - states)).max() > 0.01  # the step moved the state


def test_each_episode_keeps_its_length_and_dt_and_divergence_is_nan():
    rng = np.random.default_rng(2)
    n = 6
    states = jnp.asarray(rng.uniform(-0.3, 0.3, (n, 12)), jnp.float32)
    ctrls = jnp.asarray(rng.uniform(-1, 1, (n, 3)), jnp.float32)
    lengths = jnp.asarray([1.0, 0.75, 1.0, 0.75, 0.9, 1.0], jnp.float32)
    dts = jnp.asarray([0.04, 0.04, 0.08, 0.02, 0.05, 0.04], jnp.float32)
    batch = np.asarray(jax.vmap(simulate)(states, ctrls, lengths, dts))
    for i in range(n):
        alone = np.asarray(simulate(states[i], ctrls[i], lengths[i], dts[i]))
        np.testing.assert_array_equal(batch[i], alone)
    assert not np.allclose(batch[0], batch[2])  # same length, other dt
    assert not np.allclose(batch[0], batch[1])  # same dt, other length
    # A non-finite input, or a state past MuJoCo's bound (which MuJoCo would silently reset to
    # its initial pose), comes back NaN; the other episodes of the batch are unaffected.
    broken = states.at[1, 7].set(jnp.nan).at[3, 8].set(1e12)
    out = np.asarray(jax.vmap(simulate)(broken, ctrls, lengths, dts))
    assert np.isnan(out[1]).all() and np.isnan(out[3]).all()
    np.testing.assert_array_equal(out[[0, 2, 4, 5]], batch[[0, 2, 4, 5]])
    assert np.isnan(np.asarray(simulate(states[0], ctrls[0], lengths[0], jnp.float32(-0.01)))).all()
    # A zero step lets no time pass (MJX's behaviour), rather than failing the episode.
    np.testing.assert_array_equal(np.asarray(simulate(states[0], ctrls[0], lengths[0], jnp.float32(0.0))),
                                  np.asarray(states[0]))


def test_link_lengths_outside_the_interpolation_range_are_refused(env):
    with pytest.raises(EnvError, match="link_length"):
        env.sample_params(jax.random.PRNGKey(0), {"link_length": 2.0})
