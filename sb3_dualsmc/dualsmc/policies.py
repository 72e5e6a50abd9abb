"""The DualSMC policy: the five networks of the paper (Table "Network details") and their optimizer."""

import copy
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

from sb3_dualsmc.common.networks import (
    BeliefActor,
    DictObservationEncoder,
    ImageEncoder,
    LSTMStateEstimator,
    ObservationModel,
    Proposer,
    StateNormalizer,
    TransitionModel,
    TwinCritic,
)

#: Hidden widths of every MLP, the paper's floor-positioning sizes (REFERENCE.md section 4).
DEFAULT_NET_ARCH: dict[str, list[int]] = {
    "observation_encoder": [256, 256],  # Z: o -> 256 -> 256 -> feature_dim (16)
    "observation_head": [256, 256],  # Z: (LSTM feature, s) -> 256 -> 256 -> 1
    "proposer_encoder": [256, 256],  # P: o -> 256 -> 256 -> 64
    "proposer_head": [256, 256, 256],  # P: (feature, ε) -> 256 x 3 -> D
    "transition": [256, 256, 256],  # T: (s, a) -> 256 x 3 -> (μ, log σ, r)
    "critic": [256, 256],  # Q: (s, a) -> 256 -> 256 -> 1, twin
    "actor": [256, 256],  # π: (mean, top-M) -> 256 -> 256 -> (μ, log σ)
}


#: The networks that read a state and can take its Fourier features (``fourier_networks``)
FOURIER_NETWORKS = ("observation_model", "transition_model", "critic", "actor")


class DualSMCPolicy(BasePolicy):
    """
    Holds the networks of DualSMC: observation model Z (with its LSTM), proposer P, transition model T (which also
    predicts the reward), twin critic Q with a target copy, and the belief policy π. Acting (filtering and planning)
    is the algorithm's job: use :meth:`sb3_dualsmc.DualSMC.predict`.

    Observations are either a flat ``Box`` (Z and P each encode it with an MLP, as the paper's floor positioning) or a
    ``Dict`` of one image (a (C, H, W) ``Box``, uint8 in the replay buffer) and flat vectors, as the 3-D light-dark
    domain: then one :class:`ImageEncoder` (the paper's convolutions) is shared by Z and P and computed once per
    observation; Z trains it (P reads its features detached, so that the generator does not pull the encoder that the
    discriminator relies on), and the vectors are concatenated to its output.

    :param observation_space: the observation space: a flat ``Box``, or a ``Dict`` of one image and flat ``Box`` es
    :param action_space: the ``Box`` action space
    :param lr_schedule: learning rate schedule (the initial value is used for every optimizer)
    :param state_space: the true state's space (a ``Box``), taken from the environment
    :param top_m: M, the number of particles in π's input
    :param net_arch: hidden widths: one list for every network, or a dict overriding keys of ``DEFAULT_NET_ARCH``
    :param observation_feature_dim: size of Z's observation feature (the LSTM's input)
    :param lstm_hidden_size: width of Z's LSTM
    :param lstm_layers: depth of Z's LSTM; 0: no LSTM, Z scores a state against o_t alone (a Markov observation
        model: the history enters only through the particle weights, as in a Bayes filter); the paper's is 2
    :param proposer_feature_dim: size of P's observation feature
    :param proposer_noise_dim: size of P's noise ε
    :param image_feature_dim: size of the shared image encoder's output (``Dict`` observations)
    :param image_last_stride: stride of the image encoder's third convolution (2: the paper's table; see
        :class:`ImageEncoder`)
    :param use_proposer: build P (False for the "DualSMC w/o proposer" ablation)
    :param use_lstm_filter: also build the LSTM state estimator of the "LSTM filter" baseline
    :param n_critics: number of Q-networks
    :param state_fourier_frequencies: L, octaves of sin/cos features of the normalised state that Z's head, T, Q and π
        read besides the state itself (0: the state only, as the paper; see :class:`StateNormalizer`). The default is
        the paper's network; the floor and light-dark entries of ``zoo_configs/dualsmc.yml`` use 5 for T, Q and π
        (on the paper's input the floor agent learned one floor at a time: README, "Choices where the paper is silent")
    :param fourier_networks: which of the state-reading networks get those features: any of ``"observation_model"``
        (Z's head), ``"transition_model"``, ``"critic"``, ``"actor"``; the others read the normalised state only
    :param static_state_dims: indices of the state components that stay constant within an episode: T keeps them
        (see :class:`TransitionModel`)
    :param optimizer_class: the optimizer of all networks (one parameter group)
    :param optimizer_kwargs: extra arguments of the optimizer (Adam defaults to ``fused=True``)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        state_space: spaces.Box | None = None,
        top_m: int = 3,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        observation_feature_dim: int = 16,
        lstm_hidden_size: int = 128,
        lstm_layers: int = 2,
        proposer_feature_dim: int = 64,
        proposer_noise_dim: int = 64,
        image_feature_dim: int = 64,
        image_last_stride: int = 2,
        use_proposer: bool = True,
        use_lstm_filter: bool = False,
        n_critics: int = 2,
        state_fourier_frequencies: int = 0,
        fourier_networks: tuple[str, ...] | list[str] = FOURIER_NETWORKS,
        static_state_dims: tuple[int, ...] | list[int] = (),
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
            normalize_images=False,
        )
        if state_space is None:
            raise ValueError("DualSMCPolicy needs the state space (a gymnasium.spaces.Box)")
        self.image_key, self.vector_keys = self._split_observation_space(observation_space)
        self.state_space = state_space
        self.static_state_dims = tuple(int(i) for i in static_state_dims)
        self.top_m = top_m
        self.net_arch = self._resolve_net_arch(net_arch)
        self.observation_feature_dim = observation_feature_dim
        self.lstm_hidden_size = lstm_hidden_size
        self.lstm_layers = lstm_layers
        self.proposer_feature_dim = proposer_feature_dim
        self.proposer_noise_dim = proposer_noise_dim
        self.image_feature_dim = image_feature_dim
        self.image_last_stride = image_last_stride
        self.use_proposer = use_proposer
        self.use_lstm_filter = use_lstm_filter
        self.n_critics = n_critics
        self.state_fourier_frequencies = state_fourier_frequencies
        unknown = set(fourier_networks) - set(FOURIER_NETWORKS)
        if unknown:
            raise ValueError(f"Unknown fourier_networks {sorted(unknown)}; choose from {list(FOURIER_NETWORKS)}")
        self.fourier_networks = tuple(fourier_networks)
        self._build(lr_schedule)

    @staticmethod
    def _split_observation_space(space: spaces.Space) -> tuple[str | None, list[str]]:
        """(image key, vector keys) of a ``Dict`` space; (None, []) for a flat ``Box``; a clear error otherwise."""
        if isinstance(space, spaces.Box) and len(space.shape) == 1:
            return None, []
        if isinstance(space, spaces.Dict):
            images = [k for k, sub in space.spaces.items() if isinstance(sub, spaces.Box) and len(sub.shape) == 3]
            vectors = [k for k, sub in space.spaces.items() if isinstance(sub, spaces.Box) and len(sub.shape) == 1]
            if len(images) == 1 and len(images) + len(vectors) == len(space.spaces):
                return images[0], vectors
        raise ValueError(
            "DualSMCPolicy needs a flat Box observation space, or a Dict of exactly one (C, H, W) image Box and flat "
            f"Box vectors; got {space}"
        )

    @staticmethod
    def _resolve_net_arch(net_arch: list[int] | dict[str, list[int]] | None) -> dict[str, list[int]]:
        if net_arch is None:
            return copy.deepcopy(DEFAULT_NET_ARCH)
        if isinstance(net_arch, list | tuple):
            return {key: list(net_arch) for key in DEFAULT_NET_ARCH}
        unknown = set(net_arch) - set(DEFAULT_NET_ARCH)
        if unknown:
            raise ValueError(f"Unknown net_arch keys {sorted(unknown)}; valid keys: {sorted(DEFAULT_NET_ARCH)}")
        return {**copy.deepcopy(DEFAULT_NET_ARCH), **{k: list(v) for k, v in net_arch.items()}}

    def _dict_encoder(self, detach_image: bool) -> DictObservationEncoder:
        assert self.image_key is not None
        vector_dim = sum(int(np.prod(self.observation_space[k].shape)) for k in self.vector_keys)
        return DictObservationEncoder(self.image_key, self.vector_keys, self.image_encoder, vector_dim, detach_image)

    def _build(self, lr_schedule: Schedule) -> None:
        action_dim = int(np.prod(self.action_space.shape))
        arch = self.net_arch
        self.normalizer = StateNormalizer(self.state_space, self.state_fourier_frequencies)
        plain = StateNormalizer(self.state_space) if self.state_fourier_frequencies else self.normalizer

        def normalizer_of(network: str) -> StateNormalizer:
            return self.normalizer if network in self.fourier_networks else plain

        obs_dim = 0
        z_encoder = p_encoder = lstm_encoder = None
        if self.image_key is None:
            obs_dim = int(np.prod(self.observation_space.shape))
        else:  # one image encoder, trained by Z (or by the LSTM filter), read by P
            image_shape = self.observation_space[self.image_key].shape
            self.image_encoder = ImageEncoder(image_shape, self.image_feature_dim, last_stride=self.image_last_stride)
            z_encoder, p_encoder = self._dict_encoder(False), self._dict_encoder(True)
            lstm_encoder = self._dict_encoder(False)
        self.observation_model = ObservationModel(
            obs_dim,
            normalizer_of("observation_model"),
            arch["observation_encoder"],
            self.observation_feature_dim,
            self.lstm_hidden_size,
            self.lstm_layers,
            arch["observation_head"],
            encoder=z_encoder,
        )
        self.proposer = (
            Proposer(
                obs_dim,
                self.normalizer,
                arch["proposer_encoder"],
                self.proposer_feature_dim,
                self.proposer_noise_dim,
                arch["proposer_head"],
                encoder=p_encoder,
            )
            if self.use_proposer
            else None
        )
        self.state_estimator = (
            LSTMStateEstimator(
                obs_dim,
                self.normalizer,
                arch["observation_encoder"],
                self.observation_feature_dim,
                self.lstm_hidden_size,
                self.lstm_layers,
                arch["observation_head"],
                encoder=lstm_encoder,
            )
            if self.use_lstm_filter
            else None
        )
        self.transition_model = TransitionModel(
            normalizer_of("transition_model"), action_dim, arch["transition"], self.static_state_dims
        )
        self.critic = TwinCritic(normalizer_of("critic"), action_dim, arch["critic"], self.n_critics)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_target.requires_grad_(False)
        self.actor = BeliefActor(normalizer_of("actor"), self.top_m, action_dim, arch["actor"])
        # One optimizer and one parameter group for all networks: the same per-parameter Adam as five optimizers, in
        # one fused step (one kernel call, where the optimizer supports it).
        kwargs = dict(self.optimizer_kwargs)
        if self.optimizer_class is th.optim.Adam and "fused" not in kwargs and "foreach" not in kwargs:
            kwargs["fused"] = True
        params = list({id(p): p for m in self.trained_modules() for p in m.parameters()}.values())  # shared ones once
        self.optimizer = self.optimizer_class(params, lr=lr_schedule(1), **kwargs)

    def trained_modules(self) -> list[th.nn.Module]:
        """The trained networks (the target critic is not: it follows the critic by Polyak averaging)."""
        modules: list[th.nn.Module] = [self.observation_model, self.transition_model, self.critic, self.actor]
        if self.proposer is not None:
            modules.insert(1, self.proposer)
        if self.state_estimator is not None:
            modules.append(self.state_estimator)
        return modules

    def filter_parameters(self) -> list[th.nn.Parameter]:
        """The particle filter's trained parameters: the observation model Z's and the proposer P's (each once, e.g. an
        image encoder they share), in the optimizer's order."""
        modules = [self.observation_model] + ([self.proposer] if self.proposer is not None else [])
        ids = {id(p) for m in modules for p in m.parameters()}
        return [p for group in self.optimizer.param_groups for p in group["params"] if id(p) in ids]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            state_space=self.state_space,
            top_m=self.top_m,
            net_arch=self.net_arch,
            observation_feature_dim=self.observation_feature_dim,
            lstm_hidden_size=self.lstm_hidden_size,
            lstm_layers=self.lstm_layers,
            proposer_feature_dim=self.proposer_feature_dim,
            proposer_noise_dim=self.proposer_noise_dim,
            image_feature_dim=self.image_feature_dim,
            image_last_stride=self.image_last_stride,
            use_proposer=self.use_proposer,
            use_lstm_filter=self.use_lstm_filter,
            n_critics=self.n_critics,
            state_fourier_frequencies=self.state_fourier_frequencies,
            fourier_networks=self.fourier_networks,
            static_state_dims=self.static_state_dims,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        if getattr(self, "_training_mode", None) == mode:
            return  # module.train() walks every submodule: skip it when nothing changes (it runs every step)
        for module in self.trained_modules():
            module.train(mode)
        self.training = mode
        self._training_mode = mode

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        raise NotImplementedError(
            "DualSMC acts by filtering and planning, which needs the belief: call DualSMC.predict(obs, state, episode_start)"
        )


MlpPolicy = DualSMCPolicy
#: The same class: it reads the observation space (a ``Dict`` with an image gets the shared image encoder)
MultiInputPolicy = CnnPolicy = DualSMCPolicy
