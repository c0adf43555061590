"""Orbax checkpoints of a whole run, and the exported model (network parameters + metadata).

A run checkpoint holds the complete ``RunnerState`` (online and target parameters, optimiser
state, replay buffer, env states, PRNG keys, counters); orbax writes each one to a temporary
directory and renames it when complete, so a kill during a save leaves the previous one usable.
A model directory holds ``params/`` (orbax) and ``model.json`` (the ``DQNConfig`` and how it was
trained); ``load_model`` is what ``eval.py`` uses.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

from mars_jax.infra import distributed
from mars_jax.infra.cli import UsageError
from mars_jax.learn import config as config_lib
from mars_jax.learn import networks
from mars_jax.learn.dqn import DQNConfig, RunnerState

MODEL_FILE = "model.json"


class CheckpointError(UsageError):
    """A missing or unreadable checkpoint or model directory (one-line message)."""


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def to_saveable(tree: Any) -> Any:
    """Typed PRNG keys -> their uint32 data (orbax stores plain arrays)."""
    return jax.tree_util.tree_map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def from_saveable(tree: Any, template: Any) -> Any:
    """Undo ``to_saveable``, using ``template`` to know which leaves were keys."""
    return jax.tree_util.tree_map(
        lambda x, t: jax.random.wrap_key_data(jnp.asarray(x)) if _is_key(t) else jnp.asarray(x),
        tree,
        template,
    )


def manager(directory: str | Path, max_to_keep: int = 2) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager(Path(directory).absolute(), options=options)


def saved_steps(directory: str | Path) -> list[int]:
    """The complete checkpoints' steps in ``directory``, oldest first, without creating it
    (orbax names a finished checkpoint by its step; an unfinished save has a temporary name)."""
    directory = Path(directory)
    return sorted(int(p.name) for p in directory.iterdir() if p.name.isdigit()) if directory.is_dir() else []


def save_run(mngr: ocp.CheckpointManager, state: RunnerState) -> int:
    """Save ``state`` under its iteration number and wait until it is on disk."""
    step = int(state.iteration)
    mngr.save(step, args=ocp.args.StandardSave(to_saveable(state)), force=True)
    mngr.wait_until_finished()
    return step


def restore_run(mngr: ocp.CheckpointManager, template: RunnerState, step: int | None = None) -> RunnerState:
    """The state saved at ``step`` (default: the latest complete checkpoint)."""
    step = mngr.latest_step() if step is None else step
    if step is None:
        raise CheckpointError(f"no complete checkpoint in {mngr.directory}")
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, to_saveable(template))
    try:
        saved = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as e:  # orbax raises many types for a damaged directory
        raise CheckpointError(
            f"checkpoint {step} in {mngr.directory} is unreadable: {type(e).__name__}"
        ) from None
    return from_saveable(saved, template)


def export_model(path: str | Path, cfg: DQNConfig, params: Any, meta: dict[str, Any] | None = None) -> Path:
    """Write ``path/params`` and ``path/model.json``; returns the directory. In a multi-process
    run every process calls it (orbax's save is collective) and process 0 writes."""
    path = Path(path).absolute()
    path.mkdir(parents=True, exist_ok=True)
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(path / "params", jax.device_get(params), force=True)
    ckpt.wait_until_finished()
    if jax.process_index() == 0:
        (path / MODEL_FILE).write_text(json.dumps({"config": cfg.to_dict(), **(meta or {})}, indent=2) + "\n")
    distributed.barrier("model exported")  # nobody reads model/ before process 0 wrote it
    return path


def load_model(path: str | Path) -> tuple[DQNConfig, Any, dict[str, Any]]:
    """(config, params, metadata) of an exported model; ``CheckpointError`` when it is missing
    or damaged."""
    path = Path(path).absolute()
    if not path.is_dir():
        raise CheckpointError(f"model directory not found: {path}")
    meta_file = path / MODEL_FILE
    if not meta_file.is_file() or not (path / "params").is_dir():
        raise CheckpointError(f"{path} is not a model directory (needs {MODEL_FILE} and params/)")
    try:
        meta = json.loads(meta_file.read_text())
        cfg = config_lib.build(config_lib.check_keys(meta["config"], str(meta_file)))
    except (json.JSONDecodeError, KeyError, TypeError, config_lib.ConfigError) as e:
        raise CheckpointError(f"{meta_file} is corrupt: {str(e).splitlines()[0]}") from None
    template = jax.eval_shape(lambda: networks.init_params(cfg, jax.random.key(0)))
    try:
        params = ocp.StandardCheckpointer().restore(path / "params", template)
    except Exception as e:
        raise CheckpointError(f"{path / 'params'} is unreadable: {type(e).__name__}") from None
    return cfg, params, meta
