"""``compile_planner``: the planner runs through ``torch.compile`` and plans what the eager planner plans."""

import numpy as np
import pytest
import torch as th
from tiny import tiny_model
from torch._dynamo.utils import counters

from sb3_dualsmc import DualSMC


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
    with pytest.raises(ValueError, match="compile_planner must be True or False"):
        tiny_model(compile_planner="yes")
    _, compiled = eager_and_compiled
    compiled.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip")
    assert loaded.compile_planner is True and loaded._compiled_plan is None  # rebuilt on the first plan, not saved
    loaded.set_hyperparameters(compile_planner=False)
    assert loaded._plan_function(None, record=False) == loaded.planner.plan
    with pytest.raises(ValueError, match="compile_planner"):
        loaded.set_hyperparameters(compile_planner=1)
