"""From a trained teacher to a neurosymbolic transformer: synthesise, retrain, evaluate.

:func:`run_pipeline` is what ``nsrl synth-comm`` runs. For ``method``

* ``prog`` / ``det-prog`` — synthesise an attention program (with or without ``random``
  rules) by MCMC over a dataset of teacher rollouts, optionally cross-validating λ̃ and
  ``K``; the program goes to ``DIR/program.json`` and ``DIR/program.txt``;
* ``dt`` — fit the decision-tree baseline to the hardened teacher attention
  (``DIR/tree.json`` records the depths and accuracies);

then evaluate the teacher with that communication policy (``prog``, ``det-prog``, ``dt``),
retrain the transformer with it in place (``…-retrained``; checkpoint in
``DIR/retrained/`` in the ``nsrl.comm-teacher/1`` format) and evaluate again. Every
evaluation is written to ``DIR/eval.json``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import jax
import numpy as np

from nsrl.envs.multiagent import make
from nsrl.errors import UserInputError
from nsrl.learn import comm_checkpoint
from nsrl.learn.attention_dt import fit_tree_mask
from nsrl.learn.attention_retrain import RETRAIN_EPISODES, retrain
from nsrl.learn.attention_synth import (
    LAMBDA_GRID,
    RULES_GRID,
    SynthConfig,
    collect_dataset,
    cross_validate,
    synthesize,
)
from nsrl.learn.comm_eval import CommEvaluation, evaluate_comm
from nsrl.learn.comm_rollout import run_episode
from nsrl.learn.comm_teacher import Progress
from nsrl.models.neurosymbolic import ProgramMask
from nsrl.models.transformer import CommTransformer
from nsrl.programs.attention import AttentionProgram, to_text

METHODS = ("prog", "det-prog", "dt")


@dataclass
class PipelineResult:
    """What :func:`run_pipeline` produced."""

    method: str
    program: AttentionProgram | None
    evaluations: list[CommEvaluation]
    timings: dict[str, float]
    details: dict[str, Any]


def validation_metrics(env: Any, model: CommTransformer, mask: Any, episodes: int, seed: int) -> dict[str, float]:
    """Mean loss per step and degrees of ``episodes`` training-distribution episodes."""
    import equinox as eqx
    import jax.numpy as jnp

    @eqx.filter_jit
    def run(m: CommTransformer, msk: Any, keys: jax.Array) -> dict[str, jax.Array]:
        def one(key: jax.Array) -> dict[str, jax.Array]:
            k_params, k_episode = jax.random.split(key)
            stats = run_episode(m, env, msk, env.sample_params(k_params), k_episode, train=False)
            return {"loss": stats.loss / env.horizon + env.report_offset,
                    "max_in_degree": stats.max_in_degree, "max_out_degree": stats.max_out_degree}
        return jax.vmap(one)(keys)

    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    out = run(model, mask, keys)
    return {name: float(jnp.mean(v)) for name, v in out.items()}


def run_pipeline(teacher_dir: str | Path, out: str | Path, method: str = "prog",
                 config: SynthConfig | None = None, retrain_episodes: int = RETRAIN_EPISODES,
                 eval_episodes: int | None = None, seed: int = 0, cross_validation: bool = False,
                 lams: Sequence[float] = LAMBDA_GRID, rules: Sequence[int] = RULES_GRID,
                 validation_episodes: int = 20, progress: bool = True,
                 log: Callable[[str], None] = print, env: Any = None,
                 program_path: str | Path | None = None) -> PipelineResult:
    """Synthesise (or fit), retrain and evaluate; see the module docstring.

    ``env`` overrides the task recorded in the teacher's checkpoint (a variant of it, e.g.
    with a shorter horizon). ``program_path`` skips the dataset and the synthesis and uses
    a saved (possibly hand-edited) program instead.
    """
    if method not in METHODS:
        raise UserInputError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    if retrain_episodes < 0:
        raise UserInputError(f"retrain episodes must be at least 0, got {retrain_episodes}")
    config = config or SynthConfig()
    if method == "det-prog":
        config = replace(config, allow_random=False)
    config.validate()
    out = Path(out)
    if (out / "eval.json").exists():
        raise UserInputError(f"{out} already holds results (eval.json); choose another output directory")
    out.mkdir(parents=True, exist_ok=True)
    teacher, state = comm_checkpoint.load_model(teacher_dir)
    if state.get("baseline") != "tf-full":
        raise UserInputError(f"{teacher_dir} holds a {state.get('baseline')!r} model; synthesis needs a "
                             "tf-full teacher")
    env = make(state["task"]) if env is None else env
    timings: dict[str, float] = {}
    details: dict[str, Any] = {"teacher": str(teacher_dir), "teacher_episodes": state.get("episodes_done")}

    program = None
    if program_path is not None:
        if method == "dt" or cross_validation:
            raise UserInputError("a given program cannot be combined with --method dt or --cross-validate")
        program = AttentionProgram.load(program_path)
        if program.features.node_dim != env.node_dim or len(program.rounds) != teacher.config.rounds:
            raise UserInputError(f"{program_path}: the program does not fit {env.name} "
                                 f"({len(program.rounds)} rounds, node observation of {program.features.node_dim})")
        details["program_from"] = str(program_path)
    else:
        t = time.perf_counter()
        data = collect_dataset(env, teacher, config.rollouts, config.states_per_rollout, jax.random.PRNGKey(seed))
        timings["dataset_seconds"] = time.perf_counter() - t
        details["dataset_states"] = data.size
        log(f"dataset: {config.rollouts} teacher rollouts, {data.size} states ({timings['dataset_seconds']:.1f} s)")

    t = time.perf_counter()
    if program is not None:
        program.save(out / "program.json")
        (out / "program.txt").write_text(to_text(program) + "\n")
        mask = ProgramMask.from_program(program)
        log(to_text(program))
    elif method == "dt":
        mask, fits = fit_tree_mask(env, data, config.rules_for(env), config.features, seed=seed)
        details["trees"] = [asdict(f) for f in fits]
        (out / "tree.json").write_text(json.dumps(details["trees"], indent=2) + "\n")
        log("decision trees: " + ", ".join(f"depth {f.depth} (validation accuracy {f.validation_accuracy:.3f})"
                                           for f in fits))
    else:
        provenance = {"teacher": str(teacher_dir), "seed": seed}
        if cross_validation:
            def validate(p: AttentionProgram) -> dict[str, float]:
                return validation_metrics(env, teacher, ProgramMask.from_program(p), validation_episodes,
                                          seed + 10_000)
            best, candidates = cross_validate(env, teacher, data, config, jax.random.PRNGKey(seed + 1), validate,
                                              lams, rules, (config.features,), progress)
            program = best.program
            details["cross_validation"] = [
                {"lam": c.lam, "rules": c.rules, "features": c.features, "loss": c.loss,
                 "max_in_degree": c.max_in_degree, "max_out_degree": c.max_out_degree} for c in candidates]
            details["chosen"] = {"lam": best.lam, "rules": best.rules}
            log(f"cross-validation chose λ̃ = {best.lam}, K = {best.rules} (validation loss {best.loss:.3f})")
        else:
            program, results = synthesize(env, teacher, data, config, jax.random.PRNGKey(seed + 1), progress,
                                          provenance)
            for r in results:
                log(f"round {r.round_index + 1}: J̃ = {r.objective:.4f} (imitation {r.imitation:.4f}, degree "
                    f"{r.degree:.3f}), {r.proposals} proposals, acceptance {r.acceptance_rate:.2f}, "
                    f"{r.seconds:.1f} s")
        program.save(out / "program.json")
        (out / "program.txt").write_text(to_text(program) + "\n")
        mask = ProgramMask.from_program(program)
        log(to_text(program))
    timings["synthesis_seconds"] = time.perf_counter() - t

    evaluations = [evaluate_comm(env, teacher, method, episodes=eval_episodes, seed=seed, mask_fn=mask)]
    log(evaluations[-1].to_text())
    if retrain_episodes:
        t = time.perf_counter()
        bar = _bar(retrain_episodes, f"{env.name} retrain {method}", progress)
        model, opt_state = retrain(env, teacher, mask, retrain_episodes, seed=seed, callback=bar)
        timings["retrain_seconds"] = time.perf_counter() - t
        comm_checkpoint.save_checkpoint(out / "retrained", model, opt_state, {
            **{k: state[k] for k in ("task", "seed", "model", "teacher", "degree_bound") if k in state},
            "baseline": f"{method}-retrained", "retrained_from": str(teacher_dir),
            "episodes_done": retrain_episodes, "updates_done": -(-retrain_episodes // 4), "complete": True})
        evaluations.append(evaluate_comm(env, model, f"{method}-retrained", episodes=eval_episodes, seed=seed,
                                         mask_fn=mask))
        log(evaluations[-1].to_text())
    result = {"method": method, "timings": timings, **details,
              "evaluations": [e.to_dict() for e in evaluations]}
    (out / "eval.json").write_text(json.dumps(result, indent=2, default=_jsonable) + "\n")
    return PipelineResult(method, program, evaluations, timings, details)


def _jsonable(x: Any) -> Any:
    if isinstance(x, (np.generic,)):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def _bar(total: int, desc: str, enabled: bool) -> Callable[[Progress], None]:
    from tqdm import tqdm

    bar = tqdm(total=total, unit="ep", disable=not enabled, desc=desc)

    def update(p: Progress) -> None:
        bar.update(p.episodes_done - bar.n)
        bar.set_postfix(loss=f"{p.loss_per_step:.2f}")
        if p.episodes_done >= p.episodes_total:
            bar.close()

    return update
