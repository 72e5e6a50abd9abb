"""Per-env random draws: each env's chunk of a draw comes from its own generator, as if drawn alone."""

import pytest
import torch as th

from sb3_dualsmc.common import generators as gen


def seeded(*seeds: int) -> gen.EnvGenerators:
    return gen.EnvGenerators.seeded(list(seeds), "cpu")


@pytest.mark.parametrize(
    "draw",
    [
        lambda shape, g: gen.randn(shape, g, "cpu"),
        lambda shape, g: gen.rand(shape, g, "cpu", th.float64),
        lambda shape, g: gen.randint(7, shape, g, "cpu"),
    ],
    ids=["randn", "rand", "randint"],
)
def test_each_envs_chunk_is_what_its_generator_draws_alone(draw) -> None:
    # an env-major draw of (3 envs x 2 rows, 5): rows 2e, 2e + 1 come from env e's generator
    batch = draw((6, 5), seeded(10, 11, 12))
    for e, seed in enumerate((10, 11, 12)):
        alone = draw((2, 5), seeded(seed))
        assert th.equal(batch[2 * e : 2 * e + 2], alone)
    # and the envs' streams differ
    assert not th.equal(batch[0:2], batch[2:4])


def test_one_generator_draws_exactly_what_torch_draws() -> None:
    expected = th.randn(4, 3, generator=th.Generator().manual_seed(5))
    assert th.equal(gen.randn((4, 3), th.Generator().manual_seed(5), "cpu"), expected)
    expected = th.multinomial(th.ones(2, 6), 4, replacement=True, generator=th.Generator().manual_seed(5))
    assert th.equal(gen.multinomial(th.ones(2, 6), 4, th.Generator().manual_seed(5)), expected)
    # and a single env's EnvGenerators is that generator
    assert th.equal(gen.randn((4, 3), seeded(5), "cpu"), th.randn(4, 3, generator=th.Generator().manual_seed(5)))


def test_multinomial_draws_each_envs_rows_from_its_generator() -> None:
    probs = th.rand(4, 9, generator=th.Generator().manual_seed(0))  # 2 envs x 2 rows
    batch = gen.multinomial(probs, 5, seeded(1, 2))
    assert batch.shape == (4, 5)
    assert th.equal(batch[2:], gen.multinomial(probs[2:], 5, seeded(2)))
    assert th.equal(batch[:2], gen.multinomial(probs[:2], 5, seeded(1)))


def test_a_draw_that_does_not_split_between_the_envs_is_refused() -> None:
    with pytest.raises(ValueError, match="leading dimension 5 cannot be split between 2 envs"):
        gen.randn((5, 3), seeded(1, 2), "cpu")
    with pytest.raises(ValueError, match="cannot be split"):
        gen.multinomial(th.ones(3, 4), 1, seeded(1, 2))


def test_subset_shares_the_generators_and_state_round_trips() -> None:
    generators = seeded(1, 2, 3)
    sub = generators.subset(th.tensor([True, False, True]))
    assert len(sub) == 2 and sub.generators[1] is generators.generators[2]
    saved = generators.get_state()
    first = gen.randn((3, 4), generators, "cpu")
    generators.set_state(saved)
    assert th.equal(gen.randn((3, 4), generators, "cpu"), first)
    with pytest.raises(ValueError, match="mask of shape"):
        generators.subset(th.tensor([True, False]))
    with pytest.raises(ValueError, match="at least one generator"):
        gen.EnvGenerators([])
