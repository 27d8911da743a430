"""Orbax checkpoints of a training state plus its JSON history and description.

Each save is a step directory written by orbax to a temporary name and
renamed when complete, so a run killed mid-save keeps its previous
checkpoint. `restore` returns the newest complete one.
"""

from __future__ import annotations

import pathlib
from typing import Any

import jax
import orbax.checkpoint as ocp


def _sized(tree) -> dict:
    """The non-empty leaves of `tree` by position (orbax cannot save zero-size arrays, e.g. MJX's `act`)."""
    return {str(i): x for i, x in enumerate(jax.tree.leaves(tree)) if getattr(x, "size", 1) > 0}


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
            item_names=("state", "history", "description"),
        )

    def latest(self) -> int | None:
        return self._mngr.latest_step()

    def due(self, epoch: int) -> bool:
        return epoch % self.every == 0

    def save(self, epoch: int, state, history: list[dict], description: dict) -> None:
        self._mngr.save(epoch, args=ocp.args.Composite(
            state=ocp.args.StandardSave(_sized(state)), history=ocp.args.JsonSave({"records": history}),
            description=ocp.args.JsonSave(description)))
        self._mngr.wait_until_finished()

    def restore(self, like) -> tuple[int, Any, list[dict], dict]:
        """(epoch, state shaped like `like`, history, description) of the newest checkpoint."""
        epoch = self.latest()
        if epoch is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        r = self._mngr.restore(epoch, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(_sized(like)), history=ocp.args.JsonRestore(),
            description=ocp.args.JsonRestore()))
        return epoch, _unsized(r["state"], like), r["history"]["records"], r["description"]

    def close(self) -> None:
        self._mngr.close()
