"""
Random draws from one torch generator, or from one generator per env of a batch.

``predict(..., deterministic=True)`` must give each env the noise that env would draw alone, whatever envs sit
beside it in the batch. One generator for the batch cannot: the noise an env draws depends on how many numbers the
envs before it drew. :class:`EnvGenerators` holds one generator per env and splits every draw along its leading dimension
into n_envs equal, env-major chunks, each drawn from its env's generator; env e's noise is then a function of its own
generator alone. The filter's and the planner's tensors are env-major throughout ((n_envs, K, D), (n_envs · N, M, D)),
so every draw site splits the same way. (The batched products still round differently at another batch size, which
the planner can amplify over an episode: see ``benchmarks/batch_independence.py``.)

The functions below take ``generator`` as ``th.Generator | EnvGenerators | None`` (None: the global RNG) and draw
with torch's own functions, so that one generator (or None) draws exactly what torch would.
"""

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np
import torch as th


def mixed_seed(*keys: int) -> int:
    """A 32-bit seed mixed from several integers by ``numpy.random.SeedSequence`` (e.g. a base seed and an episode
    index), so that neighbouring keys give unrelated streams."""
    return int(np.random.SeedSequence([int(key) for key in keys]).generate_state(1)[0])


class EnvGenerators:
    """
    One torch generator per env of a batch (see the module docstring).

    :param generators: the generators, one per env, in the batch's order
    """

    def __init__(self, generators: Sequence[th.Generator]) -> None:
        if len(generators) == 0:
            raise ValueError("EnvGenerators needs at least one generator")
        self.generators = list(generators)

    @classmethod
    def seeded(cls, seeds: Sequence[int], device: th.device | str) -> "EnvGenerators":
        """One generator per seed, on ``device``."""
        return cls([th.Generator(device=device).manual_seed(int(seed)) for seed in seeds])

    def __len__(self) -> int:
        return len(self.generators)

    def subset(self, mask: th.Tensor) -> "EnvGenerators":
        """The generators of the envs where ``mask`` (n_envs,) is True (the same objects: drawing advances them)."""
        if mask.shape != (len(self),):
            raise ValueError(f"mask of shape {tuple(mask.shape)} for {len(self)} envs' generators")
        return EnvGenerators([g for g, keep in zip(self.generators, mask.tolist(), strict=True) if keep])

    def get_state(self) -> list[th.Tensor]:
        """Every generator's state, as :meth:`torch.Generator.get_state`."""
        return [g.get_state() for g in self.generators]

    def set_state(self, states: list[th.Tensor]) -> None:
        """Restore the states :meth:`get_state` returned."""
        for g, state in zip(self.generators, states, strict=True):
            g.set_state(state)


RandomSource = th.Generator | EnvGenerators | None


def _split(rows: int, generator: EnvGenerators) -> int:
    """The rows per env of a draw with ``rows`` rows, checked to split evenly."""
    if rows % len(generator) != 0:
        raise ValueError(
            f"a draw with leading dimension {rows} cannot be split between {len(generator)} envs' generators: "
            "per-env draws need env-major tensors whose leading dimension is a multiple of n_envs"
        )
    return rows // len(generator)


def _draw(torch_draw: Callable[..., th.Tensor], shape: Sequence[int], generator: RandomSource, **kwargs: Any) -> th.Tensor:
    """``torch_draw(shape, generator=..., **kwargs)``, split into one env-major chunk per env for :class:`EnvGenerators`."""
    if not isinstance(generator, EnvGenerators):
        return torch_draw(tuple(shape), generator=generator, **kwargs)
    rows = _split(int(shape[0]), generator)
    return th.cat([torch_draw((rows, *shape[1:]), generator=g, **kwargs) for g in generator.generators])


def randn(shape: Sequence[int], generator: RandomSource, device: th.device | str, dtype: th.dtype | None = None) -> th.Tensor:
    """Standard normal draws of ``shape`` (as :func:`torch.randn`)."""
    return _draw(th.randn, shape, generator, device=device, dtype=dtype)


def rand(shape: Sequence[int], generator: RandomSource, device: th.device | str, dtype: th.dtype | None = None) -> th.Tensor:
    """Uniform draws on [0, 1) of ``shape`` (as :func:`torch.rand`)."""
    return _draw(th.rand, shape, generator, device=device, dtype=dtype)


def randint(high: int, shape: Sequence[int], generator: RandomSource, device: th.device | str) -> th.Tensor:
    """Integers uniform on [0, high) of ``shape`` (as :func:`torch.randint`)."""
    return _draw(partial(th.randint, high), shape, generator, device=device)


def multinomial(probs: th.Tensor, n: int, generator: RandomSource, replacement: bool = True) -> th.Tensor:
    """``n`` draws per row of ``probs`` (R, C) (as :func:`torch.multinomial`); with per-env generators R is env-major."""
    if isinstance(generator, EnvGenerators):
        rows = _split(probs.shape[0], generator)
        return th.cat(
            [
                th.multinomial(chunk, n, replacement=replacement, generator=g)
                for chunk, g in zip(probs.split(rows), generator.generators, strict=True)
            ]
        )
    return th.multinomial(probs, n, replacement=replacement, generator=generator)
