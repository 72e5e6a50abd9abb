"""``compile_planner``: the planner runs through ``torch.compile`` and plans what the eager planner plans."""

import contextvars

import numpy as np
import pytest
import torch as th
from tiny import TINY_POLICY_KWARGS, tiny_model
from torch._dynamo.utils import counters

from sb3_dualsmc import DualSMC
from sb3_dualsmc.common.networks import BatchedMatmulLinear, reduced_precision_copy, refresh_copy, template_matmul


def parameters(model: DualSMC) -> np.ndarray:
    return np.concatenate([p.detach().flatten().numpy() for p in model.policy.parameters()])


@pytest.fixture(scope="module")
def eager_and_compiled() -> tuple[DualSMC, DualSMC]:
    """The same seeded run twice (80 env steps, 60 with the planner acting and an update each), eager and compiled."""
    models = []
    for compile_planner in (False, True):
        model = tiny_model(learning_starts=20, seed=3, compile_planner=compile_planner)
        model.learn(80)
        models.append(model)
    return models[0], models[1]


def test_the_compiled_planner_draws_the_eager_planners_noise_and_learns_the_same_run(eager_and_compiled) -> None:
    """Random ops keep eager kernels on the global RNG, so 60 planned actions and 60 updates later the two runs
    agree to float rounding: the stored actions and every parameter. And the compiled planner did run."""
    eager, compiled = eager_and_compiled
    assert eager._compiled_plan is None
    assert compiled._compiled_plan is not None
    assert compiled._compiled_plan._torchdynamo_orig_callable == compiled.planner.plan  # compiled from this planner
    assert counters["stats"]["unique_graphs"] >= 1  # and dynamo captured graphs from it
    n = compiled.replay_buffer.size()
    np.testing.assert_allclose(compiled.replay_buffer.actions[:n], eager.replay_buffer.actions[:n], atol=1e-5)
    assert not np.allclose(eager.replay_buffer.actions[20:n], eager.replay_buffer.actions[21 : n + 1])  # not constant
    np.testing.assert_allclose(parameters(compiled), parameters(eager), atol=1e-5)
    assert compiled._n_updates == eager._n_updates == 60


def test_the_whole_plan_is_one_graph_without_breaks(eager_and_compiled) -> None:
    """No data-dependent Python branch inside the plan (the degenerate-weight fallback is a select, not an ``if``):
    dynamo captures it whole, without splitting it at a host sync or printing a graph-break warning."""
    assert not counters["graph_break"], dict(counters["graph_break"])


def test_stochastic_predict_runs_compiled_and_matches_eager(eager_and_compiled) -> None:
    eager, compiled = eager_and_compiled
    obs = eager.get_env().reset()
    actions = []
    for model in (eager, compiled):
        th.manual_seed(11)
        state, taken = None, []
        for _ in range(3):
            action, state = model.predict(obs, state=state)
            taken.append(action)
        actions.append(np.array(taken))
    np.testing.assert_allclose(actions[1], actions[0], atol=1e-5)


def test_plans_with_a_private_generator_or_recorded_trajectories_run_eagerly(eager_and_compiled) -> None:
    """deterministic=True draws from a private generator, which torch.compile cannot trace: that plan is eager's,
    to the last bit; so is a plan that records its trajectories."""
    eager, compiled = eager_and_compiled
    assert compiled._plan_function(th.Generator(), record=False) == compiled.planner.plan
    assert compiled._plan_function(None, record=True) == compiled.planner.plan
    assert compiled._plan_function(None, record=False) is compiled._compiled_plan
    obs = eager.get_env().reset()
    np.testing.assert_array_equal(compiled.predict(obs, deterministic=True)[0], eager.predict(obs, deterministic=True)[0])


def test_compile_planner_is_validated_settable_and_saved(tmp_path, eager_and_compiled) -> None:
    with pytest.raises(ValueError, match="compile_planner must be True, False or 'max-autotune'"):
        tiny_model(compile_planner="yes")
    _, compiled = eager_and_compiled
    compiled.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip")
    assert loaded.compile_planner is True and loaded._compiled_plan is None  # rebuilt on the first plan, not saved
    loaded.set_hyperparameters(compile_planner=False)
    assert loaded._plan_function(None, record=False) == loaded.planner.plan
    with pytest.raises(ValueError, match="compile_planner"):
        loaded.set_hyperparameters(compile_planner=1)


# --- compile_planner="max-autotune": the planner's products through inductor's C++ GEMM template ------------------------

#: hidden layers wider than SMALL_MATMUL_DIM, so that the copies hold batched matrix products (not only sums)
WIDE = {**TINY_POLICY_KWARGS, "net_arch": [32, 32]}


@pytest.mark.parametrize(("n_in", "n_out"), [(4, 32), (32, 32), (32, 3), (3, 2)])
def test_template_matmul_is_a_batched_matrix_product_in_every_form(n_in: int, n_out: int) -> None:
    """Few inputs, few outputs or neither: each form computes x @ W."""
    gen = th.Generator().manual_seed(0)
    x, weight = th.randn(2, 7, n_in, generator=gen), th.randn(2, n_in, n_out, generator=gen)
    th.testing.assert_close(template_matmul(x, weight), th.bmm(x, weight), rtol=1e-5, atol=1e-5)
    # a (B, out, in) weight seen through .mT, as BatchedMatmulLinear stores narrow layers
    th.testing.assert_close(template_matmul(x, weight.mT.contiguous().mT), th.bmm(x, weight), rtol=1e-5, atol=1e-5)


def test_batched_matmul_copies_compute_the_networks_and_follow_their_updates() -> None:
    """The planner's copies (every layer a batched product) compute π, T and Q: in float32 to rounding, in bfloat16
    hidden layers to bf16's resolution; and after the networks train, a refresh makes them compute the new ones."""
    model = tiny_model(policy_kwargs=WIDE, mixed_precision=False)
    policy = model.policy
    gen = th.Generator().manual_seed(1)
    states, mean = th.rand(5, 2, 2, generator=gen) * 2 - 1, th.rand(5, 2, generator=gen) * 2 - 1
    actions = th.rand(5, 1, 2, generator=gen) * 2 - 1

    def outputs(actor, transition, critic) -> list[th.Tensor]:
        with th.no_grad():
            return [actor.distribution(states, mean)[0], *transition(states, actions), critic(states, actions)]

    nets = (policy.actor, policy.transition_model, policy.critic)
    fp32 = [reduced_precision_copy(net, th.float32, batched_matmul=True) for net in nets]
    bf16 = [reduced_precision_copy(net, th.bfloat16, batched_matmul=True) for net in nets]
    assert any(isinstance(m, BatchedMatmulLinear) and not m.narrow for m in fp32[0].modules())  # a bmm layer, too
    assert fp32[2].separate_bias and not policy.critic.separate_bias
    for got, want in zip(outputs(*fp32), outputs(*nets), strict=True):
        th.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    with th.autocast("cpu", dtype=th.bfloat16):
        low = outputs(*bf16)
    for got, want in zip(low, outputs(*nets), strict=True):
        assert got.dtype == th.float32  # output layers in float32
        th.testing.assert_close(got, want, rtol=0.05, atol=0.05)
    with th.no_grad():
        for p in policy.parameters():
            p.add_(0.1)
    stale = outputs(*fp32)
    for clone, net in zip(fp32, nets, strict=True):
        refresh_copy(clone, net)
    for got, old, want in zip(outputs(*fp32), stale, outputs(*nets), strict=True):
        th.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
        assert not th.allclose(old, want)


def template_run() -> DualSMC:
    """80 seeded env steps (60 planned, 60 updates) with the planner and the filter's prediction on the template."""
    model = tiny_model(
        learning_starts=20,
        seed=3,
        policy_kwargs=WIDE,
        mixed_precision=True,
        compile_planner="max-autotune",
        compile_filter=True,
    )
    model.learn(80)
    return model


@pytest.fixture(scope="module")
def template_model() -> DualSMC:
    return template_run()


def test_max_autotune_plans_on_refreshed_bf16_copies_through_the_template(template_model) -> None:
    model = template_model
    assert model._compiled_plan is not None and model._compiled_transition is not None
    assert list(model._planner_copies) == ["bf16_bmm"]  # the only copies made: every plan went through the template
    # refreshed for the last plan, which came before the last of the 60 updates
    assert model._n_updates == 60 and model._planner_copies_version["bf16_bmm"][:2] == (59, model._parameters_version)
    n = model.replay_buffer.size()
    assert np.all(np.abs(model.replay_buffer.actions[:n]) <= 1.0)
    assert not np.allclose(model.replay_buffer.actions[20:n], model.replay_buffer.actions[21 : n + 1])


def test_the_template_plan_is_the_eager_plan_of_the_same_copies_under_the_same_noise(template_model) -> None:
    """Compiled, the copies' plan draws eager's noise (fallback_random) and computes what they compute eagerly, to
    bfloat16 rounding; and what the float32 networks plan, to bf16's resolution."""
    model = template_model
    obs = model.get_env().reset()
    model.predict(obs)
    summary = model._summary
    results = []
    for compiled in (True, False, None):  # the template; its copies eagerly; the float32 networks eagerly
        model.compile_planner = "max-autotune" if compiled is not False else True
        th.manual_seed(5)
        with th.inference_mode():
            if compiled is None:
                results.append(
                    model.planner.plan(summary.mean, summary.top_states, summary.top_weights, **_plan_kwargs(model))
                )
            elif compiled:
                results.append(model._plan(summary, False))
            else:
                nets = model._planner_networks(True, batched_matmul=True)
                with th.autocast("cpu", dtype=th.bfloat16):
                    results.append(model._plan_batch(summary, False, None, True, *nets))  # record: runs eagerly
    model.compile_planner = "max-autotune"
    template, eager_copies, fp32 = results
    th.testing.assert_close(template.first_actions, eager_copies.first_actions, rtol=0, atol=2e-2)
    th.testing.assert_close(template.first_actions, fp32.first_actions, rtol=0, atol=5e-2)
    assert template.first_actions.std() > 0.05  # not a degenerate plan


def _plan_kwargs(model: DualSMC) -> dict:
    actor, transition, critic = model.policy.actor, model.policy.transition_model, model.policy.critic
    return {"policy": actor.sample, "model": transition.sample, "value": critic.min_q, "entropy_coef": model._planner_alpha()}


def test_a_seeded_max_autotune_run_is_reproduced(template_model) -> None:
    """The template's kernels are chosen without timing them, so the same seed gives the same run."""
    again = template_run()
    n = template_model.replay_buffer.size()
    np.testing.assert_array_equal(again.replay_buffer.actions[:n], template_model.replay_buffer.actions[:n])
    np.testing.assert_array_equal(parameters(again), parameters(template_model))


def test_without_bfloat16_max_autotune_is_the_plain_compiled_planner() -> None:
    """The template path needs bf16 matmuls (mixed precision on): off, "max-autotune" compiles as True does, on the
    float32 networks, and the filter's prediction stays eager."""
    model = tiny_model(mixed_precision=False, compile_planner="max-autotune", compile_filter=True)
    assert not model._uses_gemm_template(None, record=False)
    obs = model.get_env().reset()
    model.predict(obs)
    assert model._planner_copies == {} and model._compiled_transition is None


# --- compile_filter: the filter's weight update through torch.compile -------------------------------------------------


def test_the_compiled_filter_update_learns_the_eager_run() -> None:
    """The weight update draws nothing and computes in float32, so a seeded run with it is the eager run to float
    rounding: 60 planned actions, 60 updates, the stored beliefs and every parameter; and dynamo traced it whole."""
    runs = []
    for compile_filter in (False, True):
        model = tiny_model(learning_starts=20, seed=4, mixed_precision=False, compile_filter=compile_filter)
        counters.clear()
        model.learn(80)
        runs.append(model)
    eager, compiled = runs
    assert compiled.particle_filter._compiled_update is not None and eager.particle_filter._compiled_update is None
    assert not counters["graph_break"], dict(counters["graph_break"])  # Z's LSTM step too (allow_rnn)
    n = compiled.replay_buffer.size()
    np.testing.assert_allclose(compiled.replay_buffer.actions[:n], eager.replay_buffer.actions[:n], atol=1e-5)
    np.testing.assert_allclose(compiled.replay_buffer.particles[:n], eager.replay_buffer.particles[:n], atol=1e-5)
    np.testing.assert_allclose(parameters(compiled), parameters(eager), atol=1e-5)


def test_compiled_filter_updates_leave_the_threads_context_as_it_was() -> None:
    """Memory stays flat over a long run: every compiled weight update enters the same ``allow_rnn`` patch (one env
    step each), where a new one per call would set a new ContextVar in the thread's context each time."""
    model = tiny_model(mixed_precision=False, compile_filter=True)
    env = model.get_env()
    obs = env.reset()
    _, state = model.predict(obs)
    before = len(contextvars.copy_context())
    for _ in range(5):
        _, state = model.predict(obs, state=state)
    assert len(contextvars.copy_context()) == before


def test_compile_filter_is_validated_settable_and_saved(tmp_path) -> None:
    with pytest.raises(ValueError, match="compile_filter must be True or False"):
        tiny_model(compile_filter="yes")
    model = tiny_model(compile_filter=True)
    assert model.particle_filter.compile
    model.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip")
    assert loaded.compile_filter is True and loaded.particle_filter._compiled_update is not None
    loaded.set_hyperparameters(compile_filter=False)
    assert loaded.particle_filter._compiled_update is None
