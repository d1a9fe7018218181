"""Checkpoints of communication-transformer training: a directory one can open.

``DIR/state.json`` says what was trained and how far (format ``nsrl.comm-teacher/1``):
task, baseline, seed, the teacher and transformer configurations, episodes and updates
done, and the loss history. ``DIR/model.eqx`` holds the transformer's parameters and
``DIR/optimizer.eqx`` the Adam state, both written with equinox's leaf serialisation.
Files are written to temporary names and renamed into place, parameters first and the JSON
state last, so an interrupted write leaves the previous checkpoint readable.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import optax

from nsrl.errors import UserInputError
from nsrl.models.transformer import CommTransformer, TransformerConfig

FORMAT = "nsrl.comm-teacher/1"
STATE_FILE = "state.json"
MODEL_FILE = "model.eqx"
OPTIMIZER_FILE = "optimizer.eqx"


class CheckpointError(UserInputError):
    """A checkpoint directory that is missing, incomplete or of another format."""


def has_checkpoint(directory: str | Path) -> bool:
    """Whether ``directory`` holds a training state."""
    return (Path(directory) / STATE_FILE).is_file()


def save_checkpoint(directory: str | Path, model: CommTransformer, opt_state: optax.OptState,
                    state: dict[str, Any]) -> None:
    """Write the parameters, optimizer state and JSON state (``format`` is added)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    _write(directory / MODEL_FILE, lambda f: eqx.tree_serialise_leaves(f, model))
    _write(directory / OPTIMIZER_FILE, lambda f: eqx.tree_serialise_leaves(f, opt_state))
    text = json.dumps({"format": FORMAT, **state}, indent=2) + "\n"
    _write(directory / STATE_FILE, lambda f: f.write(text.encode()))


def read_state(directory: str | Path) -> dict[str, Any]:
    """The JSON state of a checkpoint directory, validated."""
    path = Path(directory) / STATE_FILE
    if not path.is_file():
        raise CheckpointError(f"{directory}: no {STATE_FILE} (not a train-comm output directory)")
    try:
        state = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: not valid JSON ({exc})") from None
    if state.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {state.get('format')!r}, expected {FORMAT!r}")
    for field in ("task", "baseline", "seed", "model", "teacher", "episodes_done", "updates_done"):
        if field not in state:
            raise CheckpointError(f"{path}: missing field {field!r}")
    return state


def transformer_config(state: dict[str, Any]) -> TransformerConfig:
    """The transformer configuration recorded in a JSON state."""
    try:
        return TransformerConfig(**state["model"])
    except TypeError as exc:
        raise CheckpointError(f"bad field 'model' in {STATE_FILE}: {exc}") from None


def load_model(directory: str | Path) -> tuple[CommTransformer, dict[str, Any]]:
    """The trained transformer of a checkpoint directory and its JSON state."""
    state = read_state(directory)
    like = CommTransformer(transformer_config(state), key=jax.random.PRNGKey(0))
    return _read(Path(directory) / MODEL_FILE, like), state


def load_training(directory: str | Path, optimizer: optax.GradientTransformation
                  ) -> tuple[CommTransformer, optax.OptState, dict[str, Any]]:
    """Model, optimizer state and JSON state to resume training from."""
    model, state = load_model(directory)
    opt_like = optimizer.init(eqx.filter(model, eqx.is_array))
    return model, _read(Path(directory) / OPTIMIZER_FILE, opt_like), state


def _read(path: Path, like: Any) -> Any:
    if not path.is_file():
        raise CheckpointError(f"{path}: missing (incomplete checkpoint)")
    try:
        return eqx.tree_deserialise_leaves(path, like)
    except Exception as exc:  # shape or size mismatch: the file does not fit the recorded config
        raise CheckpointError(f"{path}: does not match the configuration in {STATE_FILE} ({exc})") from None


def _write(path: Path, write: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
    os.replace(tmp, path)


def check_checkpoint_dir(checkpoint_dir: str | Path | None, resume: bool) -> None:
    """Raise :class:`UserInputError` unless a training run can use ``checkpoint_dir`` as asked.

    Without ``resume`` the directory must not hold a checkpoint yet; with it, it must.
    """
    exists = checkpoint_dir is not None and has_checkpoint(checkpoint_dir)
    if exists and not resume:
        raise UserInputError(f"{checkpoint_dir} already holds a checkpoint; pass --resume to continue "
                             "it or choose another output directory")
    if resume and not exists:
        raise UserInputError(f"nothing to resume: no checkpoint in {checkpoint_dir}")
