"""``update_process="filter"``: the learner process runs only the particle filter's losses (Z, P; eq. 2), and the
acting process the losses of T, Q, π and α on the same batches, in the time it would otherwise wait for the learner."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from test_update_process import adam_steps
from tiny import tiny_model

from sb3_dualsmc import DualSMC


def filter_model(in_process: bool, **overrides) -> DualSMC:
    model = tiny_model(update_process="filter", **overrides)
    model._learner_kind = "inline" if in_process else "process"
    return model


def snapshot(model: DualSMC) -> dict[str, th.Tensor]:
    tensors = {name: p.detach().clone() for name, p in model.policy.named_parameters()}
    tensors["log_ent_coef"] = model.log_ent_coef.detach().clone()
    return tensors


def changed(before: dict[str, th.Tensor], model: DualSMC) -> set[str]:
    after = snapshot(model)
    return {name for name, value in before.items() if not th.equal(value, after[name])}


def test_a_batch_drawn_by_its_indices_is_the_batch_sample_draws() -> None:
    """The actor draws each update's slots and envs (``sample_indices``) and both processes read the batch at them
    (``samples_at``): the same NumPy draws and the same transitions as SB3's ``sample``."""
    model = tiny_model(make_vec_env("FloorPositioning-v0", n_envs=2, seed=0), learning_starts=100)
    model.learn(60)
    buffer = model.replay_buffer
    np.random.seed(4)
    expected = buffer.sample(16)
    np.random.seed(4)
    slots, envs = buffer.sample_indices(16)
    assert slots.shape == envs.shape == (16,) and slots.max() < buffer.pos and set(envs) <= {0, 1}
    for a, b in zip(expected, buffer.samples_at(slots, envs), strict=True):
        assert th.equal(a, b)
    with pytest.raises(ValueError, match="slot indices of shape"):
        buffer.samples_at(slots, envs[:3])


def test_the_filter_half_trains_z_and_p_only_and_the_rl_half_everything_else() -> None:
    """The two halves of one update train disjoint networks: ``_train_filter`` the observation model and the proposer,
    ``_train_rl`` the transition model, the critic (and its target, by Polyak averaging), π and α."""
    model = tiny_model(learning_starts=20)
    model.learn(40)
    indices = [model.replay_buffer.sample_indices(model.batch_size)]
    names = {name for name, _ in model.policy.named_parameters()} | {"log_ent_coef"}
    filter_names = {n for n in names if n.startswith(("observation_model.", "proposer."))}
    assert filter_names and {id(p) for p in model.policy.filter_parameters()} == {
        id(p) for n, p in model.policy.named_parameters() if n in filter_names
    }

    before, n_updates = snapshot(model), model._n_updates
    model._train_filter(indices)
    assert changed(before, model) == filter_names and model._n_updates == n_updates + 1

    before = snapshot(model)
    model._train_rl(indices)
    moved = changed(before, model)
    assert not moved & filter_names and model._n_updates == n_updates + 1
    assert {n.split(".")[0] for n in moved} == {"transition_model", "critic", "critic_target", "actor", "log_ent_coef"}


def test_the_learner_process_runs_what_the_same_schedule_runs_in_process_and_hands_back_every_moment(one_thread) -> None:
    """With the filter's losses in a process or in this process on the same random streams, two runs end identical; the
    optimizer's moments come back merged: Z's and P's from the learner, T's, Q's and π's from the actor, each stepped
    once per update."""
    models = []
    for in_process in (False, True):
        model = filter_model(in_process, learning_starts=30, seed=3)
        model.learn(80)
        models.append(model)
    process, inline = models
    assert process._n_updates == inline._n_updates == 50
    n_trained = len(process.policy.optimizer.param_groups[0]["params"])
    assert len(process.policy.optimizer.state_dict()["state"]) == n_trained
    assert adam_steps(process) == adam_steps(inline) == {50}
    assert int(process.ent_coef_optimizer.state_dict()["state"][0]["step"]) == 50
    for a, b in zip(process.policy.parameters(), inline.policy.parameters(), strict=True):
        assert th.equal(a, b)
    assert th.equal(process.log_ent_coef, inline.log_ent_coef)
    np.testing.assert_array_equal(process.replay_buffer.actions[:80], inline.replay_buffer.actions[:80])
    assert "train/observation_loss" in process.logger.name_to_value and "train/critic_loss" in process.logger.name_to_value


def test_it_learns_differently_from_the_whole_update_in_the_learner_but_from_the_same_batches(one_thread) -> None:
    """The split changes where the RL losses run and when acting sees them (the latest update, not the one before), so
    the run is not update_process=True's; both runs' updates are real (every network moves)."""
    runs = {}
    for setting in (True, "filter"):
        model = tiny_model(update_process=setting, learning_starts=30, seed=3)
        model._learner_kind = "inline"
        before = snapshot(model)
        model.learn(80)
        runs[setting] = model
        assert changed(before, model) == set(before)  # every trained tensor (and the target critic) moved
    assert not all(
        th.equal(a, b) for a, b in zip(runs[True].policy.parameters(), runs["filter"].policy.parameters(), strict=True)
    )


class Steps(BaseCallback):
    """Per env step: the updates the filter's networks have received (the learner's count) and those π has (its Adam
    step count in this process)."""

    def __init__(self) -> None:
        super().__init__()
        self.filter_updates: list[int] = []
        self.actor_updates: list[int] = []

    def _on_step(self) -> bool:
        self.filter_updates.append(self.model._n_updates)
        state = self.model.policy.optimizer.state.get(next(self.model.policy.actor.parameters()), {})
        self.actor_updates.append(int(state["step"]) if "step" in state else 0)
        return True


def test_acting_uses_the_filter_of_one_update_earlier_and_the_latest_rl_networks(one_thread) -> None:
    steps = Steps()
    model = filter_model(True, learning_starts=20)
    model.learn(40, callback=steps)
    # after the k-th update's train call (env step 20 + k), the filter has k - 1 updates applied and π has k
    assert steps.filter_updates[21:] == list(range(0, 19)) and steps.actor_updates[21:] == list(range(1, 20))
    assert model._n_updates == 20 and adam_steps(model) == {20}  # learn returns with every update applied


def test_a_model_saved_during_learn_holds_both_halves_of_the_latest_update_and_loads_and_learns_on(tmp_path) -> None:
    class SaveOnce(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 30:
                self.model.save(tmp_path / "during.zip")
            return True

    model = filter_model(False, learning_starts=20, seed=5)
    model.learn(50, callback=SaveOnce())
    loaded = DualSMC.load(tmp_path / "during.zip", env=model.get_env())
    assert loaded.update_process == "filter" and loaded._n_updates == 9 and adam_steps(loaded) == {9}
    loaded.learn(10, reset_num_timesteps=False)  # a new learner, from the saved moments
    assert loaded._n_updates == 19 and adam_steps(loaded) == {19}


def test_the_split_needs_the_particle_filter() -> None:
    with pytest.raises(ValueError, match="True, False or 'filter'"):
        tiny_model(update_process="rl")
    with pytest.raises(ValueError, match="'lstm' filter: use update_process=True"):
        tiny_model(update_process="filter", filter_type="lstm")
    from dualsmc_envs import FullyObserved

    env = make_vec_env("FloorPositioning-v0", n_envs=1, seed=0, wrapper_class=FullyObserved)
    with pytest.raises(ValueError, match="no filter"):
        tiny_model(env, update_process="filter", full_observation=True)


def test_both_halves_of_each_update_read_the_same_batch(monkeypatch, one_thread) -> None:
    """The actor draws each update's batch indices once and sends them with the update: the learner's filter losses
    and the actor's RL losses read the same transitions, update by update, as one update of all networks does."""
    import inspect

    read: dict[str, list[tuple[bytes, bytes]]] = {"_train_filter": [], "_train_rl": []}
    samples_at = type(tiny_model().replay_buffer).samples_at

    def recording(self, batch_inds, env_indices, env=None):
        caller = inspect.stack()[1].function
        read[caller].append((batch_inds.tobytes(), env_indices.tobytes()))
        return samples_at(self, batch_inds, env_indices, env)

    monkeypatch.setattr(type(tiny_model().replay_buffer), "samples_at", recording)
    filter_model(True, learning_starts=20).learn(40)
    assert len(read["_train_rl"]) == 20 and read["_train_filter"] == read["_train_rl"]
    assert len(set(read["_train_rl"])) == 20  # a new batch for each update


def test_the_two_halves_are_exactly_one_update_of_all_networks(one_thread) -> None:
    """From the same state, batch and draws, the filter half gives Z and P what ``train``'s whole update gives them,
    and the RL half gives T, Q (and its target), π and α theirs, bit for bit: the split moves work, not what it
    computes."""
    import copy

    model = tiny_model(learning_starts=20)
    model.learn(40)
    halves = copy.deepcopy(model)
    np.random.seed(11)
    th.manual_seed(12)
    model.train(1, model.batch_size)  # draws the batch (NumPy), then the RL losses' seed, then the filter's noise
    np.random.seed(11)
    indices = [halves.replay_buffer.sample_indices(halves.batch_size)]
    th.manual_seed(12)
    th.randint(2**62, (1,))  # (the RL losses' seed, drawn before the filter's noise in train)
    halves._train_filter(indices)
    th.manual_seed(12)
    halves._train_rl(indices)  # (its first draw is that seed)
    whole, split = snapshot(model), snapshot(halves)
    assert whole.keys() == split.keys()
    for name in whole:
        assert th.equal(whole[name], split[name]), name
