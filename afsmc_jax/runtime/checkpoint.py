"""Resumable iterative work: a tuning run's optimiser loop, a worst-case search's ascent.

A :class:`Checkpoint` is one file, ``<out>/checkpoint.npz``: the state of the loop before some iteration (its
arrays, and a JSON record with the iteration, the loop's bookkeeping, the hash of the config and the code version
that wrote it: :func:`afsmc_jax.runtime.provenance.code_version`). It is written atomically
(:func:`afsmc_jax.runtime.fileio.atomic_write`) at most every ``every_s`` seconds, so a run killed at any moment
loses at most that much work, and it is listed among the command's own entries of ``<out>``
(:data:`afsmc_jax.runtime.fileio.OWNED`), so the published output replaces it: a finished run leaves none behind.

Opening it checks what a resume needs to give the result an uninterrupted run gives: the same config (else a
:class:`CheckpointError` naming ``--out``, offering ``--fresh``) and the same code (else an error naming both code
versions, offering ``--fresh`` or ``--allow-mixed``; with ``allow_mixed`` the run continues and :attr:`codes` lists
every code version that wrote part of it, for the summary). ``fresh`` ignores the file (it is replaced at the first
save).

The arrays are pytrees stored leaf by leaf (``name/0``, ``name/1``, ...); :meth:`Checkpoint.tree` rebuilds one
from a template of the same structure (the optimiser's own ``init``), so no pickling is involved.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from afsmc_jax.runtime import fileio, provenance

NAME = "checkpoint.npz"
FORMAT = 1
EVERY_S = 30.0  # default seconds between saves


def fingerprint(obj) -> str:
    """sha256 of a JSON-ready object (keys sorted): the config hash of a resumable run."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class CheckpointError(ValueError):
    """A checkpoint that this run may not resume; the message names the option (``--out``)."""


class Checkpoint:
    """The checkpoint of one resumable loop in ``out`` (see the module doc).

    ``kind``: what loop it is ("tune", "worstcase"), checked on open; ``config_hash``: what defines the run's
    result; ``code``: this process's code version (default :func:`provenance.code_version`); ``command``: the command
    recorded in ``out``'s list of entries; ``every_s``: the least time between two saves (0: at every call)."""

    def __init__(
        self,
        out: str,
        kind: str,
        config_hash: str,
        *,
        fresh: bool = False,
        allow_mixed: bool = False,
        code: dict | None = None,
        command: str | None = None,
        every_s: float = EVERY_S,
    ):
        self.out = os.path.abspath(out)
        self.path = os.path.join(self.out, NAME)
        self.kind, self.config_hash, self.command, self.every_s = kind, config_hash, command, every_s
        self.code = code if code is not None else provenance.code_version()
        self.codes = [self.code]
        self.meta: dict | None = None
        self._arrays: dict[str, np.ndarray] = {}
        self._last = -float("inf")
        if not fresh and os.path.isfile(self.path):
            self._open(allow_mixed)

    def _open(self, allow_mixed: bool) -> None:
        try:
            with np.load(self.path, allow_pickle=False) as z:
                arrays = {k: np.asarray(z[k]) for k in z.files}
            meta = json.loads(str(arrays.pop("__meta__")))
        except (OSError, ValueError, KeyError) as exc:
            raise CheckpointError(f"--out: {self.path} is unreadable ({exc}); use --fresh to start over") from None
        if meta.get("format") != FORMAT or meta.get("kind") != self.kind:
            raise CheckpointError(
                f"--out: {self.path} is not a checkpoint of afsmc {self.kind} (format {FORMAT}); use --fresh"
            )
        if meta.get("config_hash") != self.config_hash:
            raise CheckpointError(
                f"--out: {self.path} holds a {self.kind} run of a different config (hash "
                f"{str(meta.get('config_hash'))[:12]} != {self.config_hash[:12]}); use --fresh to discard it or "
                "choose another --out"
            )
        codes = meta.get("codes") or [None]
        if self.code["source"] not in {(c or {}).get("source") for c in codes}:
            if not allow_mixed:
                made = "; ".join(provenance.describe_code(c) for c in codes)
                raise CheckpointError(
                    f"--out: the {self.kind} run checkpointed in {self.path} was made by {made}, and this is "
                    f"{provenance.describe_code(self.code)}; resuming would mix two code versions in one result. "
                    "Use --fresh to start over, or --allow-mixed to continue and record the mix in the summary"
                )
            codes = [*codes, self.code]
        self.codes = codes
        self.meta, self._arrays = meta, arrays

    @property
    def resumed(self) -> bool:
        """Whether an earlier run's state was loaded (:attr:`meta` holds its record)."""
        return self.meta is not None

    def array(self, name: str) -> np.ndarray:
        """A stored array."""
        return self._arrays[name]

    def tree(self, name: str, template):
        """The stored pytree ``name``, rebuilt with the structure of ``template`` (its leaves as stored: the same
        values and dtypes the saving run held)."""
        leaves, treedef = jax.tree_util.tree_flatten(template)
        n = int(self._arrays[f"{name}/n"])
        if n != len(leaves):
            raise CheckpointError(f"--out: {self.path}: {name} has {n} leaves, the run has {len(leaves)}; use --fresh")
        stored = [self._arrays[f"{name}/{i}"] for i in range(n)]
        return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(x) for x in stored])

    def due(self) -> bool:
        """Whether :meth:`save` would write now (``every_s`` has passed since the last save)."""
        return time.monotonic() - self._last >= self.every_s

    def save(self, meta: dict, trees: dict | None = None, arrays: dict | None = None, force: bool = False) -> bool:
        """Write the state (``meta``: JSON-ready; ``trees``: named pytrees; ``arrays``: named arrays) if due or
        ``force``; returns whether it wrote. The file lists the config hash and every code version of the run."""
        if not (force or self.due()):
            return False
        record = {**meta, "format": FORMAT, "kind": self.kind, "config_hash": self.config_hash, "codes": self.codes}
        # NaN and inf round-trip (Python's JSON): a resumed run's log must equal an uninterrupted run's
        text = json.dumps(record, default=lambda o: o.item() if isinstance(o, np.generic) else str(o))
        payload = {"__meta__": np.array(text)}
        for name, tree in (trees or {}).items():
            leaves = jax.tree_util.tree_leaves(tree)
            payload[f"{name}/n"] = np.array(len(leaves))
            payload.update({f"{name}/{i}": np.asarray(x) for i, x in enumerate(leaves)})
        payload.update({k: np.asarray(v) for k, v in (arrays or {}).items()})
        buf = io.BytesIO()
        np.savez(buf, **payload)
        os.makedirs(self.out, exist_ok=True)
        fileio.claim(self.out, NAME, self.command)
        fileio.atomic_write(self.path, lambda fh: fh.write(buf.getvalue()))
        self._last = time.monotonic()
        return True


__all__ = ["EVERY_S", "NAME", "Checkpoint", "CheckpointError", "fingerprint"]
