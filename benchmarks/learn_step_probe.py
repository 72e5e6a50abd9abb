"""
Where one env's ``learn`` step goes beside its gradient update, and whether acting and the update want different
torch thread counts. A probe, not a package option; the paper's floor-positioning sizes (K = 100, N = 30, M = 3,
H = 10, batch 64), one env, one gradient update per env step.

    python benchmarks/learn_step_probe.py [--rounds 6] [--chunk-steps 120] [--kwargs JSON] [--label NAME]
        [--out benchmarks/results/learn_step_probe.json]

1. **Acting after an update.** ``predict`` alone (the filter update and the plan, as ``speed.py`` times it); the
   first ``predict`` after one gradient update and the one after it; the refresh of the planner's frozen copies of
   π, T and Q alone (which the first plan after an update does); and ``predict`` after other work of about an
   update's duration that touches no model: writing 32 MiB, summing a 2 MiB tensor 100 times (reads only), a
   20 ms busy loop in Python (no memory traffic), a 20 ms sleep. All at one torch thread; each in-between's own
   duration is reported beside it.
2. **Threads per phase.** ``learn`` in alternating rounds of ``--chunk-steps`` env steps under three thread
   settings, (acting, update) = (1, 1), (1, 2) and (2, 2) torch threads: ``learn`` runs at the acting count and each
   ``train`` call is wrapped to run at the update count. Reported per setting: the median over rounds of ``learn``'s
   env steps per second and of the median update time, every round's figure, and the time per step outside the
   updates.
3. **The update's phases** at one thread (medians over 70 updates): the batch, the filter's shared forward pass (Z's
   observation encoder and LSTM step, P's proposals), Z's loss and its backward pass, P's loss and its backward pass,
   the RL losses (T, Q, π, α) and their backward pass, Adam's step and the critic target's Polyak average.
4. **Float32 output layers with a hand-written backward.** :class:`~sb3_dualsmc.common.networks.OutputLinear` on a
   bfloat16 input casts it to float32 (a copy of Z's (64, 33, 256) activations) and its backward computes the
   input's gradient as a (2112 × 1) @ (1 × 256) product, then casts it back. A probe variant for outputs of at most
   2 features keeps the cast input for the weight's gradient and forms the input's gradient in bfloat16 by a
   broadcast product (same values to bf16 rounding). Gradient updates alternate between the two in rounds of 40
   (``--rounds`` rounds), one thread; the median update time per variant.
"""

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch as th
import torch.nn.functional as F

# benchmarks/_results.py (the script's folder is on sys.path)
from _results import paper_sizes_model, run_stamp, write_labelled

from sb3_dualsmc.common import networks
from sb3_dualsmc.common.networks import refresh_copy
from sb3_dualsmc.dualsmc.dualsmc import _backward_loss

#: (acting, update) torch threads compared in part 2
THREAD_SETTINGS = ((1, 1), (1, 2), (2, 2))


def median_ms(seconds: list[float]) -> float:
    return round(1e3 * statistics.median(seconds), 2)


def acting_after_an_update(model: Any, repeats: int = 100) -> dict[str, float]:
    """Part 1: ``predict`` alone, after an update and after work that touches no model; the copies' refresh (ms)."""
    env = model.get_env()
    obs = env.reset()
    state = model.predict(obs)[1]

    def act() -> float:
        nonlocal state
        start = time.perf_counter()
        _, state = model.predict(obs, state=state)
        return time.perf_counter() - start

    for _ in range(20):
        act()
    alone = [act() for _ in range(repeats)]
    first, second = [], []
    for _ in range(repeats):
        model.train(1, 64)
        first.append(act())
        second.append(act())
    nets = (model.policy.actor, model.policy.transition_model, model.policy.critic)
    refresh = []
    for copies in model._planner_copies.values():  # the copies the compiled plan uses (none when the plan is eager)
        for _ in range(repeats):
            start = time.perf_counter()
            for clone, net in zip(copies, nets, strict=True):
                refresh_copy(clone, net)
            refresh.append(time.perf_counter() - start)
    flush, small = th.empty(8 * 2**20), th.empty(2**19)

    def spin() -> None:
        start = time.perf_counter()
        while time.perf_counter() - start < 0.02:
            pass

    def sum_small() -> None:
        for _ in range(100):
            small.sum()

    results = {
        "predict_alone_ms": median_ms(alone),
        "first_predict_after_update_ms": median_ms(first),
        "second_predict_after_update_ms": median_ms(second),
        "refresh_planner_copies_ms": median_ms(refresh) if refresh else 0.0,
    }
    between = {
        "32mib_write": lambda: flush.fill_(1.0),
        "2mib_sum_x100": sum_small,
        "20ms_python_spin": spin,
        "20ms_sleep": lambda: time.sleep(0.02),
    }
    for name, work in between.items():
        spent, acted = [], []
        for _ in range(repeats):
            start = time.perf_counter()
            work()
            spent.append(time.perf_counter() - start)
            acted.append(act())
        results[f"predict_after_{name}_ms"] = median_ms(acted)
        results[f"{name}_itself_ms"] = median_ms(spent)
    return results


def threads_per_phase(model: Any, rounds: int, chunk_steps: int) -> dict[str, Any]:
    """Part 2: ``learn`` under each (acting, update) thread setting, in alternating rounds."""
    train = model.train
    update_threads = {"n": 1}
    update_times: list[float] = []

    def train_at(gradient_steps: int, batch_size: int = 64) -> None:
        acting = th.get_num_threads()
        th.set_num_threads(update_threads["n"])
        start = time.perf_counter()
        try:
            train(gradient_steps, batch_size)
        finally:
            update_times.append(time.perf_counter() - start)
            th.set_num_threads(acting)

    model.train = train_at
    model.learning_starts = 0
    keys = [f"acting {a}, update {u}" for a, u in THREAD_SETTINGS]
    learn_rate: dict[str, list[float]] = {key: [] for key in keys}
    update_ms: dict[str, list[float]] = {key: [] for key in keys}
    other_ms: dict[str, list[float]] = {key: [] for key in keys}
    try:
        for round_index in range(rounds + 1):  # round 0 warms every setting up (a compiled plan compiles per count)
            for key, (acting, update) in zip(keys, THREAD_SETTINGS, strict=True):
                th.set_num_threads(acting)
                update_threads["n"] = update
                update_times.clear()
                start = time.perf_counter()
                model.learn(chunk_steps if round_index else 20, reset_num_timesteps=False)
                elapsed = time.perf_counter() - start
                if round_index == 0:
                    continue
                learn_rate[key].append(round(chunk_steps / elapsed, 2))
                update_ms[key].append(median_ms(update_times))
                other_ms[key].append(round(1e3 * (elapsed - sum(update_times)) / chunk_steps, 2))
                print(f"{key}: {learn_rate[key][-1]} env steps/s, update {update_ms[key][-1]} ms", flush=True)
    finally:
        model.train = train
    return {
        "median_learn_steps_per_s": {key: statistics.median(v) for key, v in learn_rate.items()},
        "median_update_ms": {key: statistics.median(v) for key, v in update_ms.items()},
        "median_ms_per_step_outside_updates": {key: statistics.median(v) for key, v in other_ms.items()},
        "learn_rounds": learn_rate,
        "update_ms_rounds": update_ms,
    }


def update_phases(model: Any, repeats: int = 70, warmup: int = 10) -> dict[str, float]:
    """Part 3: the phases of one gradient update, as ``DualSMC.train`` runs them on one thread (ms, medians)."""
    from stable_baselines3.common.utils import polyak_update

    policy = model.policy
    policy.set_training_mode(True)
    optimizers = [policy.optimizer] + ([model.ent_coef_optimizer] if model.ent_coef_optimizer is not None else [])
    generator = th.Generator()
    names = ["batch", "filter_forward", "z_loss", "z_backward", "p_loss", "p_backward", "rl_losses", "rl_backward"]
    names += ["adam", "polyak"]
    phases: dict[str, list[float]] = {name: [] for name in [*names, "total"]}
    for step in range(warmup + repeats):
        stamps = [time.perf_counter()]
        data = model.replay_buffer.sample(64)
        stamps.append(time.perf_counter())
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        generator.manual_seed(int(th.randint(2**62, (1,))))
        logs: dict[str, list[float]] = {}
        z_term, p_term = model._filter_losses(data, logs)
        stamps.append(time.perf_counter())
        for term in (z_term, p_term):
            loss = term.compute()
            stamps.append(time.perf_counter())
            _backward_loss(loss, term.parameters)
            stamps.append(time.perf_counter())
        rl_loss = model._rl_losses(data, logs, generator)
        stamps.append(time.perf_counter())
        rl_loss.backward()
        stamps.append(time.perf_counter())
        for opt in optimizers:
            opt.step()
        stamps.append(time.perf_counter())
        polyak_update(policy.critic.parameters(), policy.critic_target.parameters(), model.tau)
        stamps.append(time.perf_counter())
        if step >= warmup:
            for name, begin, end in zip(names, stamps[:-1], stamps[1:], strict=True):
                phases[name].append(end - begin)
            phases["total"].append(stamps[-1] - stamps[0])
    return {f"update_{name}_ms": median_ms(times) for name, times in phases.items()}


class _NarrowOutput(th.autograd.Function):
    """Part 4's variant of a float32 output layer on a reduced-precision input (at most 2 outputs)."""

    @staticmethod
    def forward(ctx: Any, x: th.Tensor, weight: th.Tensor, bias: th.Tensor) -> th.Tensor:
        x32 = x.float()
        ctx.save_for_backward(x32, weight)
        ctx.input_dtype = x.dtype
        return F.linear(x32, weight, bias)

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> tuple[th.Tensor | None, ...]:
        x32, weight = ctx.saved_tensors
        grad_x = None
        if ctx.needs_input_grad[0]:
            if weight.shape[0] == 1:
                grad_x = grad.to(ctx.input_dtype) * weight[0].to(ctx.input_dtype)
            else:
                grad_x = (grad.unsqueeze(-1) * weight).sum(-2).to(ctx.input_dtype)
        rows = grad.reshape(-1, grad.shape[-1])
        grad_w = rows.t() @ x32.reshape(-1, x32.shape[-1]) if ctx.needs_input_grad[1] else None
        grad_b = rows.sum(0) if ctx.needs_input_grad[2] else None
        return grad_x, grad_w, grad_b


def output_layer_backward(model: Any, rounds: int, per_round: int = 40) -> dict[str, Any]:
    """Part 4: gradient updates with the package's output layers against the hand-written backward (ms)."""
    package = networks.OutputLinear.forward

    def narrow(self: networks.OutputLinear, x: th.Tensor) -> th.Tensor:
        if x.dtype == th.float32 or self.out_features > 2 or not x.requires_grad:
            return package(self, x)
        with th.autocast(x.device.type, enabled=False):
            return _NarrowOutput.apply(x, self.weight, self.bias)

    medians: dict[str, list[float]] = {"package": [], "hand_written_backward": []}
    try:
        for _ in range(rounds):
            for name, forward in (("package", package), ("hand_written_backward", narrow)):
                networks.OutputLinear.forward = forward  # type: ignore[method-assign]
                for _ in range(3):
                    model.train(1, 64)
                times = []
                for _ in range(per_round):
                    start = time.perf_counter()
                    model.train(1, 64)
                    times.append(time.perf_counter() - start)
                medians[name].append(median_ms(times))
    finally:
        networks.OutputLinear.forward = package  # type: ignore[method-assign]
    return {
        "output_layer_update_ms": {name: statistics.median(v) for name, v in medians.items()},
        "output_layer_update_ms_rounds": medians,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--chunk-steps", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--kwargs",
        default='{"discriminator_negatives": 16, "compile_planner": "max-autotune", "compile_filter": true}',
        help="DualSMC arguments as JSON",
    )
    parser.add_argument("--label", default="current")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "learn_step_probe.json"))
    args = parser.parse_args()
    th.set_num_threads(1)
    kwargs = json.loads(args.kwargs)
    model = paper_sizes_model(1, args.seed, kwargs)
    results: dict[str, Any] = {"kwargs": kwargs, **run_stamp(args.seed)}
    results.update(acting_after_an_update(model))
    results.update(threads_per_phase(model, args.rounds, args.chunk_steps))
    th.set_num_threads(1)
    results.update(update_phases(model))
    results.update(output_layer_backward(model, args.rounds))
    results["chunk_steps"] = args.chunk_steps
    write_labelled(results, args.label, args.out, width=36)


if __name__ == "__main__":
    main()
