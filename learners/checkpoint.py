"""Orbax checkpoints of a training state plus its JSON history and description.

Each save is a step directory written by orbax to a temporary name and
renamed when complete, so a run killed mid-save keeps its previous
checkpoint, and carries the SHA-256 of the state's leaves. `restore` returns
the newest step that restores and matches its digest; a step that fails
either is skipped with a warning naming its path, for the one before it.
"""

from __future__ import annotations

import hashlib
import pathlib
import warnings
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


def _sized(tree) -> dict:
    """The non-empty leaves of `tree` by position (orbax cannot save zero-size arrays, e.g. MJX's `act`)."""
    return {str(i): x for i, x in enumerate(jax.tree.leaves(tree)) if getattr(x, "size", 1) > 0}


def _digest(sized: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(sized, key=int):
        x = np.asarray(sized[k])
        h.update(f"{k}:{x.dtype}:{x.shape};".encode() + x.tobytes())
    return h.hexdigest()


def _unsized(saved: dict, like):
    """Rebuild `like`'s structure from `_sized` leaves, taking its zero-size leaves as they are."""
    leaves, treedef = jax.tree.flatten(like)
    return jax.tree.unflatten(treedef, [saved.get(str(i), x) for i, x in enumerate(leaves)])


class Checkpointer:
    """Save every `every` epochs into `directory`, keeping the newest `max_to_keep`."""

    def __init__(self, directory, every: int, max_to_keep: int = 2):
        if every < 1:
            raise ValueError(f"checkpoint interval must be >= 1 epoch, got {every}")
        self.directory = pathlib.Path(directory).absolute()
        self.every = every
        self._mngr = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, enable_async_checkpointing=False,
                                                 create=True),
            item_names=("state", "history", "description", "integrity"),
        )

    def latest(self) -> int | None:
        return self._mngr.latest_step()

    def due(self, epoch: int) -> bool:
        return epoch % self.every == 0

    def save(self, epoch: int, state, history: list[dict], description: dict) -> None:
        sized = _sized(state)
        self._mngr.save(epoch, args=ocp.args.Composite(
            state=ocp.args.StandardSave(sized), history=ocp.args.JsonSave({"records": history}),
            description=ocp.args.JsonSave(description), integrity=ocp.args.JsonSave({"sha256": _digest(sized)})))
        self._mngr.wait_until_finished()

    def restore(self, like) -> tuple[int, Any, list[dict], dict]:
        """(epoch, state shaped like `like`, history, description) of the newest checkpoint that restores and
        matches its digest; older ones are tried in turn, with a warning for each that does not."""
        steps = sorted(self._mngr.all_steps(), reverse=True)
        if not steps:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        errors = []
        for epoch in steps:
            try:
                r = self._mngr.restore(epoch, args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(_sized(like)), history=ocp.args.JsonRestore(),
                    description=ocp.args.JsonRestore()))
                saved = self._saved_digest(epoch)
                if saved is not None and saved != _digest(r["state"]):
                    raise ValueError("its arrays do not match the digest saved with them")
            except Exception as e:  # noqa: BLE001 - any damage: fall back to the previous step
                errors.append(e)
                warnings.warn(f"checkpoint {self.directory / str(epoch)} cannot be restored ({type(e).__name__}: "
                              f"{e}); trying the one before it", stacklevel=2)
                continue
            return epoch, _unsized(r["state"], like), r["history"]["records"], r["description"]
        raise ValueError(f"none of the checkpoints in {self.directory} (steps {steps}) can be restored; the last "
                         f"error: {errors[-1]}") from errors[-1]

    def _saved_digest(self, epoch: int) -> str | None:
        """The digest saved with `epoch` (None for a checkpoint written before digests were kept)."""
        if not (self.directory / str(epoch) / "integrity").exists():
            return None
        return self._mngr.restore(epoch, args=ocp.args.Composite(integrity=ocp.args.JsonRestore()))["integrity"][
            "sha256"]

    def close(self) -> None:
        self._mngr.close()
