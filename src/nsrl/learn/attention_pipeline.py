"""From a trained teacher to a neurosymbolic transformer: synthesise, retrain, evaluate.

:func:`run_pipeline` is what ``nsrl synth-comm`` runs. For ``method``

* ``prog`` / ``det-prog`` — synthesise an attention program (with or without ``random``
  rules) by MCMC over a dataset of teacher rollouts, optionally cross-validating λ̃ and
  ``K``; the program goes to ``DIR/program.json`` and ``DIR/program.txt``;
* ``dt`` — fit the decision-tree baseline to the hardened teacher attention
  (``DIR/tree.npz`` holds the trees, ``DIR/tree.json`` their depths and accuracies);

then evaluate the teacher with that communication policy (``prog``, ``det-prog``, ``dt``),
retrain the transformer with it in place (``…-retrained``; checkpoint in
``DIR/retrained/`` in the ``nsrl.comm-teacher/1`` format) and evaluate again. Every
evaluation is written to ``DIR/eval.json``.

The steps are separate functions — :func:`build_communication` (dataset and synthesis or
tree fit), :func:`load_communication` (the saved result), :func:`retrain_communication` —
so that ``nsrl bench comm`` (:mod:`nsrl.bench.comm_methods`) runs the same code with its
own caching.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.multiagent import make
from nsrl.errors import UserInputError
from nsrl.learn import comm_checkpoint
from nsrl.learn.attention_dt import fit_tree_mask
from nsrl.learn.attention_retrain import (RETRAIN_BATCH_SIZE, RETRAIN_EPISODES, RetrainStart, retrain,
                                          retrain_optimizer)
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
from nsrl.models.neurosymbolic import ProgramMask, TreeArrays, TreeMask
from nsrl.models.transformer import CommTransformer
from nsrl.programs.attention import AttentionProgram, FeatureMap, to_text

METHODS = ("prog", "det-prog", "dt")
TREE_FORMAT = "nsrl.attention-tree/1"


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


@dataclass
class Communication:
    """A communication policy built from a teacher: an attention program or the tree baseline."""

    method: str
    mask: ProgramMask | TreeMask
    program: AttentionProgram | None
    #: dataset size, synthesis records (per round), cross-validation, tree fits …
    details: dict[str, Any]
    #: ``dataset_seconds`` and ``synthesis_seconds`` (wall clock)
    timings: dict[str, float]


def check_method(method: str) -> str:
    """``method`` if it is one of :data:`METHODS`; else :class:`UserInputError`."""
    if method not in METHODS:
        raise UserInputError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    return method


def method_config(method: str, config: SynthConfig | None) -> SynthConfig:
    """The synthesis settings of ``method`` (``det-prog``: no ``random`` rules), validated."""
    config = config or SynthConfig()
    if check_method(method) == "det-prog":
        config = replace(config, allow_random=False)
    config.validate()
    return config


def build_communication(env: Any, teacher: CommTransformer, method: str, config: SynthConfig, out: Path,
                        seed: int = 0, cross_validation: bool = False, lams: Sequence[float] = LAMBDA_GRID,
                        rules: Sequence[int] = RULES_GRID, validation_episodes: int = 20,
                        progress: bool = True, log: Callable[[str], None] = print,
                        provenance: dict[str, Any] | None = None) -> Communication:
    """Collect the teacher dataset, then synthesise a program (thesis §5.2) or fit the tree (§7.5).

    Writes ``out/program.json`` and ``out/program.txt`` (programs) or ``out/tree.json``
    and ``out/tree.npz`` (the tree baseline); :func:`load_communication` reads them back.
    With ``cross_validation`` every (λ̃, K) of the grids is synthesised and the program with
    the lowest validation loss (ties broken by degree) is kept (§7.6).
    """
    config = method_config(method, config)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    details: dict[str, Any] = {}
    t = time.perf_counter()
    data = collect_dataset(env, teacher, config.rollouts, config.states_per_rollout, jax.random.PRNGKey(seed))
    timings["dataset_seconds"] = time.perf_counter() - t
    details["dataset_states"] = data.size
    log(f"dataset: {config.rollouts} teacher rollouts, {data.size} states ({timings['dataset_seconds']:.1f} s)")

    t = time.perf_counter()
    program = None
    if method == "dt":
        mask, fits = fit_tree_mask(env, data, config.rules_for(env), config.features, seed=seed)
        details["trees"] = [asdict(f) for f in fits]
        save_tree(mask, out, details["trees"])
        log("decision trees: " + ", ".join(f"depth {f.depth} (validation accuracy {f.validation_accuracy:.3f})"
                                           for f in fits))
    else:
        provenance = {"seed": seed, **(provenance or {})}
        if cross_validation:
            def validate(p: AttentionProgram) -> dict[str, float]:
                return validation_metrics(env, teacher, ProgramMask.from_program(p), validation_episodes,
                                          seed + 10_000)
            best, candidates = cross_validate(env, teacher, data, config, jax.random.PRNGKey(seed + 1), validate,
                                              lams, rules, (config.features,), progress)
            program = replace(best.program, provenance={**best.program.provenance, **provenance})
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
        details["proposals"] = sum(r["proposals"] for r in program.provenance.get("rounds", ()))
        if cross_validation:  # every grid point ran its own chains
            details["proposals"] *= len(details["cross_validation"])
        save_program(program, out)
        mask = ProgramMask.from_program(program)
        log(to_text(program))
    timings["synthesis_seconds"] = time.perf_counter() - t
    return Communication(method, mask, program, details, timings)


def save_program(program: AttentionProgram, out: Path) -> None:
    """``out/program.json`` and its text form ``out/program.txt`` (thesis Figure 1-4d)."""
    program.save(out / "program.json")
    (out / "program.txt").write_text(to_text(program) + "\n")


def save_tree(mask: TreeMask, out: Path, fits: list[dict[str, Any]]) -> None:
    """The fitted trees: arrays in ``out/tree.npz``, depths, features and fits in ``out/tree.json``."""
    arrays = {f"round{r}_{name}": np.asarray(value) for r, tree in enumerate(mask.trees) if tree is not None
              for name, value in tree._asdict().items()}
    np.savez(out / "tree.npz", **arrays)
    (out / "tree.json").write_text(json.dumps({
        "format": TREE_FORMAT, "depths": list(mask.depths), "has_tree": [t is not None for t in mask.trees],
        "features": mask.feature_map.to_dict(), "fits": fits}, indent=2, default=_jsonable) + "\n")


def load_tree(out: Path) -> tuple[TreeMask, list[dict[str, Any]]]:
    """The inverse of :func:`save_tree`."""
    meta = json.loads((out / "tree.json").read_text())
    if meta.get("format") != TREE_FORMAT:
        raise UserInputError(f"{out / 'tree.json'}: not a {TREE_FORMAT} file")
    with np.load(out / "tree.npz") as saved:
        trees = tuple(TreeArrays(*(jnp.asarray(saved[f"round{r}_{name}"]) for name in TreeArrays._fields))
                      if present else None for r, present in enumerate(meta["has_tree"]))
    f = meta["features"]
    feature_map = FeatureMap(kind=f["kind"], node_vectors=tuple(f["node_vectors"]), edge_vector=f["edge_vector"],
                             scale=float(f["scale"]), norm_scale=float(f["norm_scale"]))
    return TreeMask(trees, tuple(int(d) for d in meta["depths"]), feature_map), meta["fits"]


def load_communication(out: Path, method: str) -> Communication:
    """A communication policy saved by :func:`build_communication` (no timings)."""
    if check_method(method) == "dt":
        mask, fits = load_tree(out)
        return Communication(method, mask, None, {"trees": fits}, {})
    program = AttentionProgram.load(out / "program.json")
    return Communication(method, ProgramMask.from_program(program), program, {}, {})


def retrain_communication(env: Any, teacher: CommTransformer, communication: Communication, episodes: int,
                          out: Path, teacher_state: dict[str, Any], seed: int = 0, progress: bool = True,
                          provenance: dict[str, Any] | None = None) -> tuple[CommTransformer, float]:
    """Retrain every parameter with the communication policy in place (thesis §5.2, eq. 3.5–3.7).

    The model is saved to ``out`` in the ``nsrl.comm-teacher/1`` format, with a checkpoint
    every 10 % of the episodes and on Ctrl-C. An unfinished checkpoint there of the same
    retraining (same communication policy, teacher, seed and episodes) is resumed, a finished
    one is loaded; one of another retraining is refused. Returns the model and the wall-clock
    seconds of the retraining (all sessions together).
    """
    if episodes < 1:
        raise UserInputError(f"retrain episodes must be at least 1, got {episodes}")
    method = communication.method
    batch_size = RETRAIN_BATCH_SIZE
    updates = -(-episodes // batch_size)
    record = {**{k: teacher_state[k] for k in ("task", "seed", "model", "teacher", "degree_bound") if k in teacher_state},
              "baseline": f"{method}-retrained", "retrain_seed": seed, "episodes_total": episodes,
              "mask_digest": mask_digest(communication.mask), **(provenance or {})}
    start = None
    if comm_checkpoint.has_checkpoint(out):
        saved = comm_checkpoint.read_state(out)
        different = [k for k in record if k != "teacher" and saved.get(k) != record[k]]
        if different:
            raise UserInputError(f"{out} holds another retraining (its {', '.join(different)} differ); "
                                 "remove it or choose another output directory")
        model, opt_state, saved = comm_checkpoint.load_training(out, retrain_optimizer())
        if saved.get("complete"):
            return model, float(saved.get("elapsed_seconds", 0.0))
        start = RetrainStart(model, opt_state, int(saved["updates_done"]), float(saved.get("elapsed_seconds", 0.0)))

    def save(model: CommTransformer, opt_state: Any, done: int, elapsed: float) -> None:
        comm_checkpoint.save_checkpoint(out, model, opt_state, {
            **record, "episodes_done": min(done * batch_size, episodes), "updates_done": done,
            "complete": done >= updates, "elapsed_seconds": elapsed})

    bar = _bar(episodes, f"{env.name} retrain {method}", progress)
    t = time.perf_counter()
    model, _ = retrain(env, teacher, communication.mask, episodes, batch_size=batch_size, seed=seed, callback=bar,
                       start=start, save=save, checkpoint_every=max(batch_size, episodes // 10))
    seconds = time.perf_counter() - t + (start.elapsed_seconds if start else 0.0)
    return model, seconds


def mask_digest(mask: Any) -> str:
    """A digest of a communication policy's parameters (its pytree leaves), to recognise it."""
    h = hashlib.sha256(str(jax.tree_util.tree_structure(mask)).encode())  # static fields included
    for leaf in jax.tree_util.tree_leaves(mask):
        h.update(np.asarray(leaf).tobytes() if hasattr(leaf, "shape") else repr(leaf).encode())
    return h.hexdigest()[:16]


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
    if retrain_episodes < 0:
        raise UserInputError(f"retrain episodes must be at least 0, got {retrain_episodes}")
    config = method_config(method, config)
    out = Path(out)
    if (out / "eval.json").exists():
        raise UserInputError(f"{out} already holds results (eval.json); choose another output directory")
    out.mkdir(parents=True, exist_ok=True)
    teacher, state = comm_checkpoint.load_model(teacher_dir)
    if state.get("baseline") != "tf-full":
        raise UserInputError(f"{teacher_dir} holds a {state.get('baseline')!r} model; synthesis needs a "
                             "tf-full teacher")
    env = make(state["task"]) if env is None else env
    details: dict[str, Any] = {"teacher": str(teacher_dir), "teacher_episodes": state.get("episodes_done")}

    if program_path is not None:
        if method == "dt" or cross_validation:
            raise UserInputError("a given program cannot be combined with --method dt or --cross-validate")
        program = AttentionProgram.load(program_path)
        if program.features.node_dim != env.node_dim or len(program.rounds) != teacher.config.rounds:
            raise UserInputError(f"{program_path}: the program does not fit {env.name} "
                                 f"({len(program.rounds)} rounds, node observation of {program.features.node_dim})")
        details["program_from"] = str(program_path)
        save_program(program, out)
        log(to_text(program))
        communication = Communication(method, ProgramMask.from_program(program), program, {}, {})
    else:
        communication = build_communication(env, teacher, method, config, out, seed, cross_validation, lams, rules,
                                            validation_episodes, progress, log, {"teacher": str(teacher_dir)})
    details.update(communication.details)
    timings = dict(communication.timings)
    mask = communication.mask

    evaluations = [evaluate_comm(env, teacher, method, episodes=eval_episodes, seed=seed, mask_fn=mask)]
    log(evaluations[-1].to_text())
    if retrain_episodes:
        model, timings["retrain_seconds"] = retrain_communication(
            env, teacher, communication, retrain_episodes, out / "retrained", state, seed, progress,
            {"retrained_from": str(teacher_dir)})
        evaluations.append(evaluate_comm(env, model, f"{method}-retrained", episodes=eval_episodes, seed=seed,
                                         mask_fn=mask))
        log(evaluations[-1].to_text())
    result = {"method": method, "timings": timings, **details,
              "evaluations": [e.to_dict() for e in evaluations]}
    (out / "eval.json").write_text(json.dumps(result, indent=2, default=_jsonable) + "\n")
    return PipelineResult(method, communication.program, evaluations, timings, details)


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
