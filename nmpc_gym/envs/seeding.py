"""Seeded random generators as Gymnasium's ``Env.reset(seed=...)`` makes them, cheaper.

Gymnasium seeds an env with ``gymnasium.utils.seeding.np_random(seed)``:
``np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))``. Most of its cost
is ``SeedSequence.generate_state(4, np.uint64)``, the 256 bits ``PCG64`` is seeded with,
which depend on the seed alone. :func:`np_random` computes them once per seed (a small
cache of the most recent seeds) and hands them to ``PCG64`` through a
:class:`PresetSeedSequence`, a ``SeedSequence`` with the same entropy, pool and spawn
behaviour that answers that one request from the cache. The generator is a new object on
every call, in the state Gymnasium's would be in, so its draws are the same numbers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PresetSeedSequence", "np_random"]

#: Seeds whose PCG64 seeding words are kept (the most recently used ones).
CACHE_SIZE = 64
_words: dict[int, np.ndarray] = {}


class PresetSeedSequence(np.random.SeedSequence):
    """A ``numpy.random.SeedSequence`` of ``entropy`` (same pool, spawn keys and children)
    whose ``generate_state(4, np.uint64)``, the request ``PCG64`` makes when it is seeded,
    returns a copy of ``words``, the result ``SeedSequence(entropy).generate_state(4,
    np.uint64)`` computed before (set by :func:`np_random`; its spawned children have
    none); every other request is computed as usual."""

    _preset: np.ndarray | None = None
    """The words (``None``: none; set on the instance, see :func:`np_random`)."""

    def generate_state(self, n_words, dtype=np.uint32):
        if self._preset is not None and n_words == 4 and dtype is np.uint64:
            return self._preset.copy()
        return super().generate_state(n_words, dtype)


def np_random(seed: int) -> tuple[np.random.Generator, int]:
    """``(generator, seed)`` as ``gymnasium.utils.seeding.np_random(seed)`` returns them
    for a non-negative int ``seed`` (the same generator state, hence the same draws; its
    ``bit_generator.seed_seq`` a :class:`PresetSeedSequence` of that entropy)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    words = _words.get(seed)
    if words is None:
        words = np.random.SeedSequence(seed).generate_state(4, np.uint64)
        words.setflags(write=False)
        if len(_words) >= CACHE_SIZE:
            del _words[next(iter(_words))]  # the oldest entry
        _words[seed] = words
    seq = PresetSeedSequence(seed)
    seq._preset = words
    return np.random.Generator(np.random.PCG64(seq)), seed
