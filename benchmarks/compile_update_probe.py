"""
Does ``torch.compile`` pay for DualSMC's gradient update (the filter's losses, eq. 2) at the paper's floor sizes?
A probe, not a package option.

    python benchmarks/compile_update_probe.py [--threads 1] [--rounds 3] [--negatives 16] [--chunk 240]
        [--out benchmarks/results/compile_update_probe.json]

Session 15 found the update slower when Z's and P's heads were compiled. This probe finds why and what a workaround
is worth, in one process (one env, ``discriminator_negatives=--negatives``, bf16 autocast as ``learn`` uses it on
AMX, float32 elsewhere):

1. **Micro-kernels** on 262,144 floats (the size of one hidden layer's activations of Z's batch, 64 × 16 × 256):
   ``relu(x)``, ``x * 2 + 1`` and the mask ``x <= 0``, eager and compiled. Inductor's CPU code stores a boolean mask
   through ``VecMask<float>::store(bool*)`` (the generic ``Vectorized<bool>`` of torch's headers), which here is
   ~20× slower than eager; ReLU's backward (``threshold_backward``) saves exactly such a mask.
2. **The filter's losses, forward and backward** (Z's LSTM step and head on 1 + 16 + 16 candidates, P's proposals and
   its adversarial loss scored by a frozen Z, as in ``DualSMC._filter_losses``): eager; compiled with a plain ReLU
   (the package's ``networks.ReLU`` patched to ``torch.relu``, whose backward saves a boolean mask); and compiled with
   the package's ReLU, whose backward inside a compiled graph multiplies by ``sign(out)`` (no boolean is saved: the
   same gradient, exactly). Z's LSTM step is traced with dynamo's ``allow_rnn`` (without it the graph breaks there).
3. **``learn``'s rate** (env steps per second, one env, ``compile_planner=True``), in alternating rounds of
   ``--chunk`` steps: the eager filter losses against the compiled ones with the sign ReLU (``--chunk 0`` skips it).

All random draws happen outside the compiled graph, so both versions consume the global RNG alike.
"""

import argparse
import time
import types
from pathlib import Path
from typing import Any

import torch as th
import torch.nn.functional as F
from _results import paper_sizes_model, run_stamp, timed, write_labelled
from torch import nn

from sb3_dualsmc.common.networks import ReLU, allow_rnn, frozen_call
from sb3_dualsmc.dualsmc.dualsmc import LossTerm


def plain_relu(self: nn.Module, x: th.Tensor) -> th.Tensor:
    """ReLU with its own backward (a saved boolean mask), also inside a compiled graph: the "stock" version."""
    return th.relu(x)


#: the package's ReLU (``sb3_dualsmc.common.networks.ReLU``): its backward is grad · sign(out) inside compiled graphs
SIGN_RELU = ReLU.forward
EAGER_RELU = plain_relu


def micro(repeats: int) -> dict[str, float]:
    x = th.randn(64 * 16 * 256)
    out = {}
    for name, fn in (("relu", th.relu), ("affine", lambda x: x * 2 + 1), ("bool_mask", lambda x: x <= 0)):
        compiled = th.compile(fn, dynamic=False)
        compiled(x)
        out[f"{name}_eager_us"] = 1e3 * timed(lambda fn=fn: fn(x), repeats, 5)
        out[f"{name}_compiled_us"] = 1e3 * timed(lambda compiled=compiled: compiled(x), repeats, 5)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=240, help="learn steps per round and version (0: no learn rounds)")
    parser.add_argument("--negatives", type=int, default=16, help="discriminator_negatives (n of each kind per transition)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "compile_update_probe.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    results: dict[str, Any] = {"threads": args.threads, "negatives": args.negatives, **micro(200)}

    n_k = args.negatives
    model = paper_sizes_model(1, args.seed, {"discriminator_negatives": n_k, "compile_planner": True})
    model.predict(model.get_env().reset())
    model.policy.set_training_mode(True)
    z_model, proposer = model.policy.observation_model, model.policy.proposer
    autocast = {"device_type": "cpu", "dtype": th.bfloat16, "enabled": model._autocast_dtype is not None}
    results["autocast_bf16"] = autocast["enabled"]

    def losses(obs: Any, h: th.Tensor, c: th.Tensor, states: th.Tensor, particles: th.Tensor, noise: th.Tensor) -> tuple:
        with th.autocast(**autocast):
            features, _ = z_model.encode(obs, (h, c))
            proposals = proposer.normalizer.squash(proposer.head(proposer.encoder(obs, None), noise))
        proposals = model.particle_filter.condition(proposals, obs)
        with th.autocast(**autocast):
            logits = z_model.logits(features, th.cat([states.unsqueeze(1), particles, proposals.detach()], 1)).float()
        real, fake_filter, fake_proposer = logits[:, 0], logits[:, 1 : 1 + n_k], logits[:, 1 + n_k :]
        z_loss = -(F.logsigmoid(real) + F.logsigmoid(-fake_filter).mean(-1) + F.logsigmoid(-fake_proposer).mean(-1)).mean()
        with th.autocast(**autocast):  # P's loss, scored by Z with its parameters frozen: trains P only
            fooled = frozen_call(z_model.head, features.detach(), z_model.normalizer.features(proposals)).squeeze(-1)
        return z_loss, -F.logsigmoid(fooled.float()).mean()

    def draws(data: Any) -> tuple[th.Tensor, th.Tensor]:
        keep = th.rand(data.particles.shape[:2]).topk(n_k, dim=1).indices
        particles = data.particles.gather(1, keep.unsqueeze(-1).expand(-1, -1, data.particles.shape[-1]))
        return particles, th.randn(data.particles.shape[0], n_k, proposer.noise_dim)

    data = model.replay_buffer.sample(64)
    inputs = (data.observations, data.hidden_h, data.hidden_c, data.states, *draws(data))
    stock = th.compile(losses, dynamic=False)
    # a copy of the function with its own code object: dynamo caches graphs per code object, and its guards do not
    # see ReLU.forward being swapped, so the two versions need two code objects
    code = losses.__code__.replace(co_name="losses_sign_relu")
    signed = th.compile(types.FunctionType(code, losses.__globals__, code.co_name, None, losses.__closure__), dynamic=False)

    def run(fn: Any, relu: Any) -> None:
        ReLU.forward = relu
        with allow_rnn():
            sum(fn(*inputs)).backward()

    start = time.perf_counter()
    run(stock, EAGER_RELU)
    run(signed, SIGN_RELU)
    results["compile_s"] = time.perf_counter() - start
    for r in range(args.rounds):
        results[f"filter_eager_ms_{r}"] = timed(lambda: run(losses, EAGER_RELU), 40, 3)
        results[f"filter_compiled_ms_{r}"] = timed(lambda: run(stock, EAGER_RELU), 40, 3)
        results[f"filter_compiled_sign_relu_ms_{r}"] = timed(lambda: run(signed, SIGN_RELU), 40, 3)
        print({k: round(v, 2) for k, v in results.items() if k.endswith(f"_{r}")}, flush=True)

    eager_filter_losses = model._filter_losses

    def compiled_filter_losses(data: Any, logs: dict[str, list[float]]) -> list[LossTerm]:
        batch_inputs = (data.observations, data.hidden_h, data.hidden_c, data.states, *draws(data))

        def loss() -> th.Tensor:
            with allow_rnn():
                return sum(signed(*batch_inputs))

        return [LossTerm(loss)]

    def learn_rate(filter_losses: Any, relu: Any, steps: int) -> float:
        model._filter_losses, ReLU.forward = filter_losses, relu
        start = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - start)

    model.learning_starts = 0
    if args.chunk > 0:
        learn_rate(eager_filter_losses, EAGER_RELU, 50)  # warm-up: the planner compiles for learn's thread count
        learn_rate(compiled_filter_losses, SIGN_RELU, 50)
    for r in range(args.rounds if args.chunk > 0 else 0):
        results[f"learn_eager_steps_per_s_{r}"] = learn_rate(eager_filter_losses, EAGER_RELU, args.chunk)
        results[f"learn_compiled_sign_relu_steps_per_s_{r}"] = learn_rate(compiled_filter_losses, SIGN_RELU, args.chunk)
        print({k: round(v, 1) for k, v in results.items() if k.startswith("learn") and k.endswith(f"_{r}")}, flush=True)
    ReLU.forward = SIGN_RELU
    results.update(run_stamp(args.seed))
    write_labelled(results, args.label, args.out)


if __name__ == "__main__":
    main()
